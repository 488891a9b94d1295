"""The units TTOBench files may state, per quantity, and their factors to SI.

This is the one conversion table of the TTOBench reader (:mod:`train_advisory.io.ttobench`):
the units are exactly those that TTOBench v1.5's own validators accept (``utils/validate_tracks.py``,
``validate_trains.py``, ``validate_journeys.py``) for each field, and a value in SI is the value as
written times the factor. A unit that is not in its quantity's row is an
:class:`~train_advisory.errors.InputError` naming the file, the field, the allowed units and, when
the unit belongs to another quantity (power given in ``km/h``), which quantity that is.

``kg/m`` is TTOBench's third spelling of a tunnel drag coefficient: N/(m/s)^2 = kg/m.
"""

from __future__ import annotations

from typing import NoReturn

from train_advisory.io.checker import Checker, shown
from train_advisory.units import KMH_PER_MPS

KN_PER_KMH = 1e3 * KMH_PER_MPS          # kN/(km/h) in N/(m/s)
KN_PER_KMH2 = 1e3 * KMH_PER_MPS**2      # kN/(km/h)^2 in N/(m/s)^2

# quantity -> {unit as TTOBench writes it: factor to SI}; the SI unit of the quantity is the one
# whose factor is 1 and is listed first
UNITS: dict[str, dict[str, float]] = {
    "length": {"m": 1.0, "km": 1e3},                     # positions, stops, lengths, radii, altitude
    "mass": {"kg": 1.0, "t": 1e3},
    "speed": {"m/s": 1.0, "km/h": 1.0 / KMH_PER_MPS},
    "force": {"N": 1.0, "kN": 1e3},
    "power": {"W": 1.0, "kW": 1e3, "MW": 1e6},
    "acceleration": {"m/s^2": 1.0},
    "time": {"s": 1.0},
    "area": {"m^2": 1.0},
    "gradient": {"permil": 1e-3},                        # TTOBench slopes are in permil only
    "fraction": {"-": 1.0, "%": 1e-2},                   # rho, efficiencies, ETCS speed uncertainty
    "count": {"-": 1.0},                                 # num seats, num coaches
    "factor": {"-": 1.0},                                # ETCS correction factors, M_NVAVADH
    "linear resistance": {"N/(m/s)": 1.0, "kN/(m/s)": 1e3, "kN/(km/h)": KN_PER_KMH},
    "quadratic resistance": {"N/(m/s)^2": 1.0, "kN/(m/s)^2": 1e3, "kN/(km/h)^2": KN_PER_KMH2},
    "tunnel resistance": {"N/(m/s)^2": 1.0, "kN/(km/h)^2": KN_PER_KMH2, "kg/m": 1.0},
}

# what each quantity is called in a message ("a power unit")
_NAMES = {"linear resistance": "linear resistance coefficient", "quadratic resistance":
          "quadratic resistance coefficient", "tunnel resistance": "tunnel drag coefficient",
          "count": "count", "factor": "dimensionless factor"}


def si_unit(quantity: str) -> str:
    """The SI unit of ``quantity`` (``"m"`` for length)."""
    return next(iter(UNITS[quantity]))


def allowed_units(quantity: str) -> tuple[str, ...]:
    return tuple(UNITS[quantity])


def _quantities_of(unit) -> list[str]:
    return [q for q, units in UNITS.items() if unit in units and q not in ("count", "factor")]


def _fail_unit(check: Checker, field: str, quantity: str, unit) -> NoReturn:
    allowed = ", ".join(UNITS[quantity])
    name = _NAMES.get(quantity, quantity)
    others = _quantities_of(unit) if isinstance(unit, str) else []
    if unit is None:
        check.fail(field, f"missing unit: give one of {allowed} ({name})")
    if others:
        kind = " or ".join(_NAMES.get(q, q) for q in others)
        check.fail(field, f"{shown(unit)} is a {kind} unit, not a {name} unit: give one of {allowed}")
    check.fail(field, f"unknown unit {shown(unit)} for a {name}: give one of {allowed}")


def factor_to_si(check: Checker, field: str, quantity: str, unit) -> float:
    """The factor from ``unit`` to SI for ``quantity``; ``field`` (the key path of the unit, e.g.
    ``mass.unit``) names it in the error when the unit is not one TTOBench allows there."""
    factor = UNITS[quantity].get(unit) if isinstance(unit, str) else None
    if factor is None:
        _fail_unit(check, field, quantity, unit)
    return factor

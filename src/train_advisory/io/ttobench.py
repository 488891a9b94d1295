"""Import TTOBench track, train and journey JSON files (Kouzoupis et al., BSD-2) into the core models.

TTOBench states a unit beside every value; each one is checked and converted to SI here:
km/h, kN, kW, %, kN/(km/h) and kN/(km/h)^2. Curvatures are ``[position, radius at start, radius
at end]`` rows (a clothoid when the radii differ; ``"infinity"`` = straight; the sign only gives
the direction, so the curve resistance uses ``|1/R|``). Tunnels are ``[start, length,
cross-section]``. What TTOBench does not give is set so that the term vanishes, and said so in the
train's name: no auxiliary power, no curve resistance, constant efficiencies (``a = c = 0``).
TTOBench's maximum acceleration and deceleration cap the force capacities (``F <= m (1 + rho) a``),
since the model bounds forces, not accelerations.

Keys are those of the TTOBench format (its tracks/, trains/ and journeys/ READMEs, v1.5); the ones
it defines that the model has no use for (``num seats``, ``ETCS braking data``) are accepted and
ignored, any other key is an error. ``metadata`` is free-form (TTOBench: "a dictionary of
key-value pairs"); only its ``id`` and ``associated track`` are read.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from train_advisory.io.checker import Checker, Section, read_input
from train_advisory.model.line import MAX_LINE_LENGTH_M, CurveSection, Line, Station, StepProfile, Tunnel
from train_advisory.model.train import (
    MAX_CARS,
    MAX_TRAIN_LENGTH_M,
    Capacity,
    Davis,
    LinearEfficiency,
    Train,
    TunnelResistance,
)
from train_advisory.units import KMH_PER_MPS, kmh_to_mps, permil_to_ratio

_FACTORS = {  # unit -> factor to SI
    "m": 1.0, "kg": 1.0, "-": 1.0, "m^2": 1.0, "s": 1.0, "m/s^2": 1.0,
    "km/h": 1.0 / KMH_PER_MPS, "kN": 1e3, "kW": 1e3, "%": 1e-2, "permil": 1e-3,
    "kN/(km/h)": 1e3 * KMH_PER_MPS, "kN/(km/h)^2": 1e3 * KMH_PER_MPS**2,
}

TRACK_KEYS = {"metadata", "altitude", "stops", "speed limits", "gradients", "curvatures", "tunnels",
              "ETCS braking data"}
TRACK_ETCS_KEYS = {"M_NVAVADH", "Kt_int"}
TRAIN_KEYS = {"metadata", "num seats", "num coaches", "length", "mass", "rho", "max traction power",
              "max reg braking power", "max traction force", "max reg braking force", "max pn braking force",
              "max acceleration", "max deceleration", "max speed", "rolling resistance r0", "rolling resistance r1",
              "rolling resistance r2", "tunnel resistance", "ETCS braking data",
              "efficiency traction", "efficiency reg brake"}   # the efficiencies: "documentation pending"
TRAIN_ETCS_KEYS = {"A_brake_emergency", "A_brake_service", "K_dry_rst", "K_wet_rst", "T_traction", "T_be", "T_bs",
                   "v_uncertainty"}
JOURNEY_KEYS = {"metadata", "timing points"}
SCALAR_KEYS = {"unit", "value"}
ROWS_KEYS = {"units", "values"}


def _read(path: Path) -> tuple[Section, Checker]:
    """The file's top level, as a section whose keys are checked by the caller."""
    data, check = read_input(path, "json")
    return Section(check, data), check


def _metadata(top: Section, keys: tuple[str, ...]) -> dict[str, str | None]:
    meta = top.section("metadata", None, required=False)
    return {k: meta.string(k, None) for k in keys}


def _scalar(top: Section, key: str, expected_units: tuple[str, ...], default=None, **bounds) -> float:
    """``{"unit": U, "value": x}`` in SI; ``bounds`` apply to the value as written (in U)."""
    if not top.has(key):
        if default is not None:
            return default
        top.raw(key)   # missing key
    entry = top.section(key, SCALAR_KEYS)
    unit = entry.data.get("unit")
    if unit not in expected_units:
        top.check.fail(entry.key("unit"), f"expected one of {expected_units}, got {unit!r}")
    value = entry.data.get("value")
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        top.check.fail(entry.key("value"), f"must be a finite number, got {value!r}")
    value = entry.number("value", **bounds)
    return value * _FACTORS[unit]


def _rows(top: Section, key: str, units: dict[str, str], required: bool = True) -> list[list]:
    """``{"units": {name: unit, ...}, "values": [[...], ...]}``: the rows, one value per unit name."""
    if not top.has(key):
        if required:
            top.raw(key)   # missing key
        return []
    entry = top.section(key, ROWS_KEYS)
    check = top.check
    if not isinstance(entry.data.get("units"), dict):
        check.fail(entry.key("units"), "missing units")
    got = entry.section("units", units)
    for name, unit in units.items():
        if got.data.get(name) != unit:
            check.fail(got.key(name), f"expected {unit!r}, got {got.data.get(name)!r}")
    values = entry.data.get("values")
    if not isinstance(values, list) or (required and not values):
        check.fail(entry.key("values"), "must be a non-empty list of rows")
    return check.rows(values, entry.key("values"), (len(units),), False)


def _cell(check: Checker, rows_key: str, i: int, j: int, value, **bounds) -> float:
    return check.number(value, f"{rows_key}.values[{i}][{j}]", **bounds)


def _radius_to_curvature(value, check: Checker, field: str) -> float:
    if isinstance(value, str) and value.strip().lower() in ("infinity", "inf"):
        return 0.0
    if isinstance(value, bool) or not isinstance(value, (int, float)) or value == 0 or not math.isfinite(value):
        check.fail(field, f"radius must be a non-zero number or 'infinity', got {value!r}")
    return 1.0 / abs(float(value))


def _etcs(top: Section, allowed: set[str]):
    """TTOBench's ETCS braking data: the keys are checked, the values are not used."""
    top.section("ETCS braking data", allowed, required=False)


def load_ttobench_track(path: str | Path) -> Line:
    path = Path(path)
    src = str(path)
    top, check = _read(path)
    top.no_unknown_keys(TRACK_KEYS)
    track_id = _metadata(top, ("id",))["id"] or path.stem
    stops_ok = top.has("stops") and isinstance(top.data["stops"], dict)
    stop_entry = top.section("stops", {"unit", "values"}) if stops_ok else None
    if stop_entry is None or stop_entry.data.get("unit") != "m" or not stop_entry.data.get("values"):
        check.fail("stops", "must give 'unit': 'm' and a non-empty list of positions")
    stops = stop_entry.numbers("values", nonempty=True, minimum=0.0, maximum=MAX_LINE_LENGTH_M)
    if any(b <= a for a, b in zip(stops, stops[1:])):
        check.fail("stops.values", "stop positions must be strictly increasing")
    length = stops[-1]

    def step(key, value_unit_name, value_unit, convert, required=True, **bounds):
        rows = _rows(top, key, {"position": "m", value_unit_name: value_unit}, required=required)
        if not rows:   # optional and absent (gradients: a level track)
            return StepProfile(np.array([0.0]), np.array([0.0]))
        starts = np.array([_cell(check, key, i, 0, r[0]) for i, r in enumerate(rows)])
        values = np.array([convert(_cell(check, key, i, 1, r[1], **bounds)) for i, r in enumerate(rows)])
        if starts[0] != 0.0 or np.any(np.diff(starts) <= 0) or starts[-1] >= length:
            check.fail(f"{key}.values", "positions must start at 0, increase and stay before the last stop")
        return StepProfile(starts, values)

    gradients = step("gradients", "slope", "permil", permil_to_ratio, required=False)
    limits = step("speed limits", "velocity", "km/h", kmh_to_mps, minimum=0.0, exclusive=True)
    curves = []
    rows = _rows(top, "curvatures", {"position": "m", "radius at start": "m", "radius at end": "m"},
                 required=False)
    for i, row in enumerate(rows):
        start = _cell(check, "curvatures", i, 0, row[0])
        end = _cell(check, "curvatures", i + 1, 0, rows[i + 1][0]) if i + 1 < len(rows) else length
        k0 = _radius_to_curvature(row[1], check, f"curvatures.values[{i}][1]")
        k1 = _radius_to_curvature(row[2], check, f"curvatures.values[{i}][2]")
        if end <= start:
            check.fail(f"curvatures.values[{i}]", "positions must increase")
        if k0 > 0 or k1 > 0:
            curves.append(CurveSection(start, end, k0, k1))
    tunnels = []
    rows = _rows(top, "tunnels", {"position": "m", "length": "m", "cross section": "m^2"}, required=False)
    for i, row in enumerate(rows):
        start, tlen = _cell(check, "tunnels", i, 0, row[0]), _cell(check, "tunnels", i, 1, row[1])
        section = _cell(check, "tunnels", i, 2, row[2], minimum=0.0, exclusive=True)
        if tlen <= 0 or start < 0 or start + tlen > length:
            check.fail(f"tunnels.values[{i}]", "tunnel must have a positive length inside the track")
        tunnels.append(Tunnel(start, start + tlen, section))
    altitude = _scalar(top, "altitude", ("m",), default=0.0)
    _etcs(top, TRACK_ETCS_KEYS)
    stations = tuple(Station(f"stop {i} ({p:g} m)", p) for i, p in enumerate(stops))
    return Line(line_id=track_id, name=f"TTOBench {track_id}", length_m=length, gradients=gradients,
                speed_limits=limits, curves=tuple(curves), tunnels=tuple(tunnels), stations=stations,
                start_altitude_m=altitude, source=src)


def load_ttobench_train(path: str | Path) -> Train:
    path = Path(path)
    src = str(path)
    top, check = _read(path)
    top.no_unknown_keys(TRAIN_KEYS)
    train_id = _metadata(top, ("id",))["id"] or path.stem
    pos, nonneg = {"minimum": 0.0, "exclusive": True}, {"minimum": 0.0}
    mass = _scalar(top, "mass", ("kg",), **pos)
    rho = _scalar(top, "rho", ("%",), default=0.0, **nonneg)
    eta_t = _scalar(top, "efficiency traction", ("%",))
    eta_r = _scalar(top, "efficiency reg brake", ("%",))
    if not (0 < eta_t <= 1 and 0 <= eta_r <= 1):
        check.fail("efficiency traction", "efficiencies must lie in (0, 100] %")
    tunnel = []
    rows = _rows(top, "tunnel resistance", {"cross section": "m^2", "coefficient": "kN/(km/h)^2"}, required=False)
    if top.has("tunnel resistance") and not rows:
        check.fail("tunnel resistance.values", "must be a non-empty list of rows")
    for i, (section, coeff) in enumerate(rows):
        tunnel.append(TunnelResistance(_cell(check, "tunnel resistance", i, 0, section, **pos),
                                       _cell(check, "tunnel resistance", i, 1, coeff, **nonneg)
                                       * _FACTORS["kN/(km/h)^2"]))
    vmax = _scalar(top, "max speed", ("km/h",), default=-1.0, **pos)
    # TTOBench bounds the acceleration and deceleration; the model bounds forces, so the force
    # capacities are capped at what gives those accelerations on the flat
    inertia = mass * (1.0 + rho)
    a_max = _scalar(top, "max acceleration", ("m/s^2",), default=math.inf, **pos)
    d_max = _scalar(top, "max deceleration", ("m/s^2",), default=math.inf, **pos)
    traction_force = min(_scalar(top, "max traction force", ("kN",), **pos), inertia * a_max)
    ebrake_force = min(_scalar(top, "max reg braking force", ("kN",), **nonneg), inertia * d_max)
    pn_force = min(_scalar(top, "max pn braking force", ("kN",), default=0.0, **nonneg),
                   max(inertia * d_max - ebrake_force, 0.0))
    cars = _scalar(top, "num coaches", ("-",), default=1.0, minimum=1.0, maximum=MAX_CARS)
    if not float(cars).is_integer():
        check.fail("num coaches.value", f"must be a whole number, got {cars:g}")
    _scalar(top, "num seats", ("-",), default=0.0, **nonneg)   # not used by the model
    _etcs(top, TRAIN_ETCS_KEYS)
    return Train(
        train_id=train_id,
        name=f"TTOBench {train_id} (no auxiliary power, no curve resistance, constant efficiencies)",
        mass_kg=mass, rotating_mass_factor=1.0 + rho,
        length_m=_scalar(top, "length", ("m",), default=0.0, maximum=MAX_TRAIN_LENGTH_M, **nonneg),  # 0: point mass
        cars=int(cars),
        davis=Davis(_scalar(top, "rolling resistance r0", ("kN",), **nonneg),
                    _scalar(top, "rolling resistance r1", ("kN/(km/h)",), **nonneg),
                    _scalar(top, "rolling resistance r2", ("kN/(km/h)^2",), **nonneg)),
        traction=Capacity(traction_force, _scalar(top, "max traction power", ("kW",), **pos)),
        electric_brake=Capacity(ebrake_force, _scalar(top, "max reg braking power", ("kW",), **nonneg)),
        pneumatic_brake_force_n=pn_force,
        traction_efficiency=LinearEfficiency(0.0, eta_t), recovery_efficiency=LinearEfficiency(0.0, eta_r),
        aux_power_w=0.0, curve_resistance_k_m=0.0,
        max_speed_mps=vmax if vmax > 0 else None, tunnel_resistance=tuple(tunnel), source=src,
    )


def load_ttobench_journey(path: str | Path):
    """A TTOBench journey: timing points ``[position, lower time, upper time, lower speed, upper
    speed]`` (m, s, s, km/h, km/h; null = unbounded). A point with both speeds 0 is a stop; two
    rows at the same position are the arrival and the departure windows of a stop with dwell.
    Returns a :class:`~train_advisory.model.journey.MultiStopJourney` split into legs between stops."""
    from train_advisory.model.journey import Leg, MultiStopJourney, TimingWindow

    path = Path(path)
    src = str(path)
    top, check = _read(path)
    top.no_unknown_keys(JOURNEY_KEYS)
    meta = _metadata(top, ("id", "associated track"))
    rows = _rows(top, "timing points", {"position": "m", "lower time constraint": "s",
                                        "upper time constraint": "s", "lower speed constraint": "km/h",
                                        "upper speed constraint": "km/h"})

    def num(value, i, j, what, convert=lambda x: x):
        if value is None:
            return None
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            check.fail(f"timing points.values[{i}][{j}]", f"{what} must be a number or null, got {value!r}")
        return float(convert(value))

    points = []
    for i, row in enumerate(rows):
        pos = num(row[0], i, 0, "position")
        if pos is None:
            check.fail(f"timing points.values[{i}][0]", "position is required")
        if pos < 0:
            check.fail(f"timing points.values[{i}][0]", f"position must be >= 0, got {pos:g}")
        t_lo, t_hi = num(row[1], i, 1, "lower time"), num(row[2], i, 2, "upper time")
        v_lo, v_hi = num(row[3], i, 3, "lower speed", kmh_to_mps), num(row[4], i, 4, "upper speed", kmh_to_mps)
        if t_lo is not None and t_hi is not None and t_hi < t_lo:
            check.fail(f"timing points.values[{i}]", f"upper time {t_hi:g} s is before lower {t_lo:g} s")
        if v_lo is not None and v_hi is not None and v_hi < v_lo:
            check.fail(f"timing points.values[{i}]", f"upper speed {row[4]:g} km/h is under lower {row[3]:g} km/h")
        if v_lo is not None and v_lo < 0:
            check.fail(f"timing points.values[{i}][3]", f"lower speed must be >= 0, got {row[3]:g}")
        if points and pos < points[-1][0]:
            check.fail(f"timing points.values[{i}][0]", "positions must not decrease")
        points.append((pos, t_lo, t_hi, v_lo, v_hi, i))

    def is_stop(pt):
        return pt[3] == 0.0 and pt[4] == 0.0

    if not points or not is_stop(points[0]) or not is_stop(points[-1]):
        check.fail("timing points.values", "the first and last timing points must be stops (speed 0)")
    legs = []
    origin, departure = points[0][0], points[0][1] or 0.0
    windows = []
    k = 1
    while k < len(points):
        pt = points[k]
        if is_stop(pt) and pt[0] > origin:
            dep_window = None
            if k + 1 < len(points) and points[k + 1][0] == pt[0]:
                dep_window = points[k + 1]
                k += 1
            legs.append(Leg(origin_m=origin, destination_m=pt[0], earliest_departure_s=departure,
                            arrival_earliest_s=pt[1], arrival_latest_s=pt[2], timing_points=tuple(windows)))
            windows = []
            origin = pt[0]
            departure = (dep_window[1] if dep_window and dep_window[1] is not None else pt[1]) or 0.0
            if dep_window is not None and legs:
                legs[-1] = legs[-1].with_next_departure(dep_window[1], dep_window[2])
        elif is_stop(pt):
            check.fail(f"timing points.values[{pt[5]}]", "a stop at the origin position of its leg")
        else:
            windows.append(TimingWindow(pt[0], pt[1], pt[2], pt[3], pt[4]))
        k += 1
    return MultiStopJourney(journey_id=meta["id"] or path.stem, track_id=meta["associated track"] or "",
                            legs=tuple(legs), source=src)

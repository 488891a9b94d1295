"""The library of candidate effects: physical terms the paper's model may lack.

Each candidate is a model term with its own parameters, in SI, and a rule to put it into a
:class:`~train_advisory.model.train.Train` (most set a :class:`~train_advisory.model.train.ModelEffects`
field, ``curve_resistance`` corrects ``curve_resistance_k_m``). Calibration fits each candidate on
top of the calibrated model and keeps the ones that predict held-out runs better
(:mod:`train_advisory.calibration.effect_search`); the chosen ones are written into the calibrated train file,
so the simulator and the optimiser use them from then on.

``wind_offset`` is a constant wind along the line's chainage (like a wind file): on runs that all go
the same way it is exactly a change of Davis A and B (``C (v - w)^2 = C v^2 - 2 C w v + C w^2``),
so it is identifiable only from runs in both directions, where its sign relative to the train
changes; :func:`library` marks it not identifiable, with that reason, when the identification
runs all go one way.

``adhesion_limit`` caps the traction force. Under the inverse method the measured kinematics are
imposed, so a cap the real train already obeyed changes no energy: it has no energy signature and
cannot be identified from these data (``identifiable = False``); its evidence is the envelope of
the reconstructed traction force, reported for a human to judge.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from train_advisory.model.train import Train


@dataclass(frozen=True)
class EffectParameter:
    name: str          # the ModelEffects field (or Train field) it sets; the unit is in the name
    start: float       # where the fit starts
    scale: float       # a plausible size of the parameter (the fit's unit step)
    lower: float
    upper: float
    neutral: float = 0.0   # the value at which the term is absent (inf: a cap that never bites)


@dataclass(frozen=True)
class EffectCandidate:
    id: str
    description: str
    parameters: tuple[EffectParameter, ...]
    setter: Callable[[Train, dict[str, float]], Train]
    identifiable: bool = True
    why_not_identifiable: str = ""     # the reason given when ``identifiable`` is False

    def apply(self, train: Train, values: dict[str, float]) -> Train:
        return self.setter(train, values)

    def start_values(self, train: Train) -> dict[str, float]:
        return {p.name: p.start for p in self.parameters}


def _effects(train: Train, values: dict[str, float]) -> Train:
    return train.with_effects(**values)


def _curve(train: Train, values: dict[str, float]) -> Train:
    return train.replace(curve_resistance_k_m=values["curve_resistance_k_m"])


NO_ENERGY_SIGNATURE = "no energy signature under the inverse method: not identifiable from these data"


def one_way_wind_reason(direction_label: str) -> str:
    return (f"every identification run goes {direction_label}: a constant wind is then a change of Davis A "
            f"and B (A + C w^2, B - 2 C w), confounded with them; runs in both directions identify it")


def library(nominal: Train, directions: set | None = None) -> tuple[EffectCandidate, ...]:
    """The candidates, with start values and bounds scaled to the train; ``directions``: those of
    the identification runs (``model.line.Direction``; None: not known, every candidate is tried)
    — with one only, ``wind_offset`` is not identifiable (see the module docstring)."""
    one_way = directions is not None and len(directions) == 1
    wind_reason = one_way_wind_reason(f"towards {next(iter(directions)).label} chainage") if one_way else ""
    m = nominal.mass_kg
    p_regen = max(nominal.electric_brake.max_power_w * nominal.recovery_efficiency.intercept, 1.0)
    f_max = nominal.traction.max_force_n
    return (
        EffectCandidate("tunnel_drag", "extra aerodynamic drag c f v|v| in tunnels (f: share of cars inside)",
                        (EffectParameter("tunnel_extra_c_n_per_mps2", 0.0, 2.0, 0.0, 60.0),), _effects),
        EffectCandidate("mass_offset", "the actual mass differs from the declared one",
                        (EffectParameter("mass_offset_kg", 0.0, 0.02 * m, -0.2 * m, 0.2 * m),), _effects),
        EffectCandidate("aux_power_traction", "auxiliaries draw k P_T more under traction (cooling)",
                        (EffectParameter("aux_per_traction_power", 0.0, 0.01, 0.0, 0.3),), _effects),
        EffectCandidate("regen_limit", "power fed back to the catenary is capped (not receptive)",
                        (EffectParameter("regen_max_power_w", 0.8 * p_regen, 0.1 * p_regen, 0.0, 2.0 * p_regen,
                                         math.inf),),
                        _effects),
        EffectCandidate("curve_resistance", "curve resistance coefficient k of m g k / R wrong or missing",
                        (EffectParameter("curve_resistance_k_m", nominal.curve_resistance_k_m, 0.3, 0.0, 10.0,
                                         nominal.curve_resistance_k_m),),
                        _curve),
        EffectCandidate("wind_offset", "a constant wind the forecast does not have, along increasing chainage",
                        (EffectParameter("wind_offset_mps", 0.0, 1.0, -20.0, 20.0),), _effects,
                        identifiable=not one_way, why_not_identifiable=wind_reason),
        EffectCandidate("meter_delay", "the energy meter's clock lags the kinematics",
                        (EffectParameter("meter_delay_s", 0.0, 1.0, -30.0, 30.0),), _effects),
        EffectCandidate("adhesion_limit", "traction force capped below the motors' capacity (wet rail)",
                        (EffectParameter("adhesion_max_force_n", f_max, 0.05 * f_max, 0.2 * f_max, f_max, f_max),),
                        _effects, identifiable=False, why_not_identifiable=NO_ENERGY_SIGNATURE),
        EffectCandidate("speed_dependent_efficiency", "traction efficiency eta_T gains e v",
                        (EffectParameter("traction_efficiency_per_mps", 0.0, 2e-4, -3e-3, 3e-3),), _effects),
    )


def candidate_ids(nominal: Train) -> list[str]:
    return [c.id for c in library(nominal)]

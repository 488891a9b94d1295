"""Selection and validation by extrapolation : runs unlike the fitted ones.

Fitting runs like the validation runs is not the test that matters: the advice drives
differently (longer coasts, other power levels, the other direction). The *extrapolation set*
holds runs unlike the identification runs — by driving style (an eco-driver following the
project's own plan) and by direction (a return run) — and the effect search
(:mod:`train_advisory.calibration.effect_search`) judges every candidate on them too, with the
model fitted on the identification runs only (extrapolation runs are never fitted):

- a candidate the cross-validation selects is **rejected** when it makes the extrapolation runs
  worse: their mean error rises by more than ``max_worsening_pct`` (relative) and by more than
  ``worsening_floor_pct`` (absolute, the noise of a 0.1 % error);
- a candidate the cross-validation does not select is **selected by extrapolation** when the
  extrapolation error without it is above what the method explains (``explained_pct``, the
  search's threshold for "unexplained": below it there is nothing left to explain, and a term
  fitted to two runs' noise would be named) and it lowers that error by at least
  ``min_reduction_pct``, on at least ``min_consistency`` of the extrapolation runs, with its
  parameters determined and off their bounds (the same gates as the cross-validation's): a term
  that same-style runs absorb into the base parameters (a heavier train looks like a less
  efficient one) shows when the style changes;
- among the candidates that pass, the one with the lowest extrapolation error is taken.

The validation set stays a pure check: never fitted, never used to choose. Besides the paper's
metric (relative L2 norm of the cumulative energy along the run) each run's error on its total
energy (:func:`total_energy_error_pct`) is reported: what a plan's energy prediction is judged on.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from train_advisory.calibration.identification import RunModel
from train_advisory.model.train import Train


@dataclass(frozen=True)
class ExtrapolationSettings:
    min_reduction_pct: float = 25.0     # selected by extrapolation: its error drops this much ...
    min_consistency: float = 0.75       # ... on this share of the extrapolation runs
    max_worsening_pct: float = 5.0      # rejected: the extrapolation error rises more than this (relative) ...
    worsening_floor_pct: float = 0.02   # ... and more than this (absolute, % points)


@dataclass(frozen=True)
class ExtrapolationEvidence:
    """A candidate's effect on the extrapolation runs: the mean error with it and without it (the
    model of the round before), the relative reduction and the share of runs it improves."""

    error_pct: float
    base_error_pct: float
    reduction_pct: float
    improved_runs: float
    per_run_error_pct: dict[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {"error_pct": self.error_pct, "error_without_pct": self.base_error_pct,
                "reduction_pct": self.reduction_pct, "improved_runs": self.improved_runs,
                "per_run_error_pct": dict(self.per_run_error_pct)}


def total_energy_error_pct(model: RunModel, train: Train) -> float:
    """The model's error on the run's total net energy, % (signed: + the model draws more): the
    cumulative energy at the run's last sample point, simulated on the measured trajectory,
    against the meter's."""
    measured = float(model.measured_at(train.effects.meter_delay_s)[-1])
    return 100.0 * (float(model.simulated_at(train)[-1]) / measured - 1.0) if measured else float("nan")


class Extrapolation:
    """The extrapolation runs and the rule that judges candidates on them."""

    def __init__(self, models: list[RunModel], settings: ExtrapolationSettings | None = None):
        self.models = list(models)
        self.settings = settings or ExtrapolationSettings()

    def __bool__(self) -> bool:
        return bool(self.models)

    @property
    def run_ids(self) -> list[str]:
        return [m.run_id for m in self.models]

    def errors(self, train: Train) -> np.ndarray:
        return np.array([m.error(train) for m in self.models])

    def evidence(self, train: Train, without: Train) -> ExtrapolationEvidence:
        with_e, base_e = self.errors(train), self.errors(without)
        mean, base = float(with_e.mean() * 100), float(base_e.mean() * 100)
        return ExtrapolationEvidence(
            error_pct=mean, base_error_pct=base, reduction_pct=100.0 * (1.0 - mean / base) if base > 0 else 0.0,
            improved_runs=float(np.mean(with_e < base_e)),
            per_run_error_pct={m.run_id: float(e * 100) for m, e in zip(self.models, with_e)})

    def worsens(self, ev: ExtrapolationEvidence) -> bool:
        s = self.settings
        rise = ev.error_pct - ev.base_error_pct
        return rise > s.worsening_floor_pct and ev.error_pct > ev.base_error_pct * (1 + s.max_worsening_pct / 100)

    def verdict(self, cv_ok: bool, cv_reason: str, ev: ExtrapolationEvidence, gates_ok: bool,
                explained_pct: float) -> tuple[bool, str]:
        """(selected?, reason) of a candidate whose cross-validation verdict is (``cv_ok``,
        ``cv_reason``); ``gates_ok``: identifiable, determined, not at a bound; ``explained_pct``:
        the error the method explains (see the module docstring)."""
        s = self.settings
        change = f"extrapolation error {ev.base_error_pct:.3f} -> {ev.error_pct:.3f} %"
        if self.worsens(ev):
            return False, f"{change}: the extrapolation runs get worse" + ("" if cv_ok else f"; {cv_reason}")
        if cv_ok:
            return True, f"passes ({change})"
        if (gates_ok and ev.base_error_pct > explained_pct and ev.reduction_pct >= s.min_reduction_pct
                and ev.improved_runs >= s.min_consistency):
            return True, f"selected by extrapolation: {change} ({ev.reduction_pct:.0f} % lower), although {cv_reason}"
        return False, cv_reason

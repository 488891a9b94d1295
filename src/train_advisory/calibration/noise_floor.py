"""The noise floor of a calibration, estimated from the data.

A residual is "unexplained" when the held-out error stays above the noise floor: what the data
themselves allow, from three components, each in the units of the error metric (the relative L2
norm of the cumulative-energy residual, mean over runs, %):

- **meter resolution**: the energy meter's quantum, read from the steps of its cumulative
  counters (the smallest step, checked to divide the others), and what flooring both counters to
  it does to the metric (a uniform error on each, ``q / sqrt(6)`` on their difference, against the
  run's measured energy);
- **run-to-run repeatability**: the spread of the final model's residuals across runs of the same
  journey (same departure and arrival), on a common grid of positions: what differs between two
  runs of one journey that the model does not follow (recorder noise, and what the model misses
  that depends on the driving). None where no journey was run twice;
- **reproduction**: the inverse method's own error. Every identification run is simulated by
  the calibrated model itself (the reconstructed command through the RK4 simulator), measured
  again with the noise estimated from the run (position and speed noise from the raw samples
  against the smoothed kinematics, the meter's quantum and period, the same sample instants), and
  calibrated again from the nominal parameters with the selected effects: the error that remains
  although the truth is in the model (the larger of that refit's error, in-sample and so a little
  optimistic, and the error under the model that made the runs: what a perfect model leaves).

The floor is the largest of the three, the repeatability counted up to ``repeatability_cap``
(2) times the reproduction error: runs of one journey that differ by more than the recorder's
noise can make differ either by noise the recorder model lacks or by a model error that depends
on the driving (an extra power over a stretch of line costs a slow run more than a fast one), and
calling that noise would hide exactly what "unexplained" is for; the note says so. The
threshold for "unexplained" is ``factor`` times the floor (default 3: a held-out error three
times what noise alone leaves is not noise).
``report.json`` ``effects.noise_floor`` gives each component, how it was estimated, the floor and
the threshold.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from train_advisory.calibration.identification import (
    CalibrationSettings,
    Identification,
    RunModel,
    identify,
    mean_error_pct,
)
from train_advisory.calibration.inverse import check_forward, invert
from train_advisory.io.measured_run import MeasuredRun
from train_advisory.model.train import Train


@dataclass(frozen=True)
class NoiseFloor:
    meter_quantum_j: float
    meter_resolution_pct: float
    repeatability_pct: float | None
    repeatability_journeys: list[str]
    reproduction_pct: float
    reproduction_at_model_pct: float   # the simulated runs' error under the model that made them
    position_noise_m: float
    speed_noise_mps: float
    floor_pct: float
    factor: float
    repeatability_counted_pct: float | None
    threshold_pct: float
    notes: list[str] = field(default_factory=list)

    def to_dict(self) -> dict:
        return {
            "components_pct": {"meter_resolution": self.meter_resolution_pct,
                               "repeatability": self.repeatability_pct,
                               "reproduction": self.reproduction_pct},
            "how": {
                "meter_resolution": f"quantum {self.meter_quantum_j / 3.6e6:.3g} kWh from the meters' cumulative "
                                    "steps; flooring both counters: q / sqrt(6) against each run's energy",
                "repeatability": "spread of the final model's residuals across runs of the same journey "
                                 f"({', '.join(self.repeatability_journeys) or 'no journey run twice'})",
                "reproduction": "each identification run simulated by the calibrated model (its reconstructed "
                                f"command), measured again (position noise {self.position_noise_m:.2f} m, speed "
                                f"noise {self.speed_noise_mps:.3f} m/s, estimated from the runs; the meter's "
                                "quantum and instants), calibrated again: the error that remains, "
                                f"or under the model that made them ({self.reproduction_at_model_pct:.3f} %) "
                                "if larger"},
            "meter_quantum_j": self.meter_quantum_j,
            "position_noise_m": self.position_noise_m, "speed_noise_mps": self.speed_noise_mps,
            "floor_pct": self.floor_pct, "factor": self.factor, "threshold_pct": self.threshold_pct,
            "repeatability_counted_pct": self.repeatability_counted_pct,
            "rule": "floor = the largest component (the repeatability up to twice the reproduction); "
                    "unexplained when the held-out error > factor x floor",
            "notes": list(self.notes),
        }


def meter_quantum_j(run: MeasuredRun) -> float:
    """The meter's quantum: the smallest step of its cumulative counters (0 when they are not
    quantised: steps that are no multiples of it)."""
    steps = np.concatenate([np.diff(run.consumed_j), np.diff(run.regenerated_j)])
    steps = steps[steps > 1e-6]
    if len(steps) == 0:
        return 0.0
    q = float(steps.min())
    multiples = steps / q
    if np.max(np.abs(multiples - np.round(multiples))) > 1e-3 * max(q, 1.0):
        return 0.0
    return q


def _robust_std(x: np.ndarray) -> float:
    return float(1.4826 * np.median(np.abs(x - np.median(x)))) if len(x) else 0.0


def recorder_noise(model: RunModel) -> tuple[float, float]:
    """Position and speed noise of the run: robust spread of the raw samples about the smoothed
    kinematics (moving samples only)."""
    run, kin = model.run, model.kin
    moving = run.speed_mps > 1.0
    s = np.interp(run.state_t_s[moving], kin.t_s, kin.position_m)
    v = np.interp(run.state_t_s[moving], kin.t_s, kin.speed_mps)
    return _robust_std(run.position_m[moving] - s), _robust_std(run.speed_mps[moving] - v)


def _journey(model: RunModel) -> str:
    r = model.run
    ends = (r.line.chainage.chainage_m(r.departure_m), r.line.chainage.chainage_m(r.arrival_m))
    return f"{r.line.line_id} km {ends[0] / 1e3:.1f}-{ends[1] / 1e3:.1f}"


def repeatability_pct(models: list[RunModel], train: Train) -> tuple[float | None, list[str]]:
    groups: dict[str, list[RunModel]] = {}
    for m in models:
        groups.setdefault(_journey(m), []).append(m)
    norms, used = [], []
    for key, ms in groups.items():
        if len(ms) < 2:
            continue
        lo = max(m.sample_position_m[0] for m in ms)
        hi = min(m.sample_position_m[-1] for m in ms)
        if hi <= lo:
            continue
        grid = np.arange(lo, hi, ms[0].sample_position_m[1] - ms[0].sample_position_m[0])
        curves = np.array([np.interp(grid, m.sample_position_m, m.residual(train)) for m in ms])
        dev = curves - curves.mean(axis=0)
        n = len(ms)
        norms += (np.linalg.norm(dev, axis=1) * math.sqrt(n / (n - 1))).tolist()
        used.append(f"{key} ({n} runs)")
    return (float(np.mean(norms) * 100.0) if norms else None), used


def _remeasured(model: RunModel, train: Train, position_noise_m: float, speed_noise_mps: float, quantum_j: float,
                rng: np.random.Generator) -> MeasuredRun:
    """The run as the calibrated model drives it (its reconstructed command), measured again."""
    run = model.run
    sim = model.sim.with_train(model.train_for(train))
    traj = check_forward(invert(run, sim, model.kin), sim)
    t = run.state_t_s
    pos = np.interp(t, traj.t_s, traj.position_m) + rng.normal(0.0, position_noise_m, len(t))
    speed = np.interp(t, traj.t_s, traj.speed_mps)
    speed = np.maximum(speed + rng.normal(0.0, speed_noise_mps, len(t)) * (speed > 0.05), 0.0)
    lagged = run.meter_t_s - train.effects.meter_delay_s
    cons = np.interp(lagged, traj.t_s, traj.consumed_j, left=0.0)
    regen = np.interp(lagged, traj.t_s, traj.regenerated_j, left=0.0)
    if quantum_j > 0:
        cons, regen = np.floor(cons / quantum_j) * quantum_j, np.floor(regen / quantum_j) * quantum_j
    return dataclasses.replace(run, position_m=np.maximum.accumulate(pos), speed_mps=speed, consumed_j=cons,
                               regenerated_j=regen)


def estimate_noise_floor(models: list[RunModel], final: Identification, nominal: Train,
                         calibration: CalibrationSettings | None = None, factor: float = 3.0,
                         seed: int = 12, repeatability_cap: float = 2.0) -> NoiseFloor:
    """The noise floor of the calibration of ``models`` whose final model is ``final``."""
    notes: list[str] = []
    quanta = [meter_quantum_j(m.run) for m in models]
    q = float(np.median(quanta)) if quanta else 0.0
    meter = float(np.mean([q / math.sqrt(6.0) * math.sqrt(len(m.sample_position_m))
                           / max(float(np.linalg.norm(m.measured_at(0.0))), 1.0) for m in models]) * 100.0)
    repeat, journeys = repeatability_pct(models, final.train)
    noise = [recorder_noise(m) for m in models]
    pos_noise = float(np.median([n[0] for n in noise]))
    speed_noise = float(np.median([n[1] for n in noise]))
    rng = np.random.default_rng(seed)
    synthetic = [RunModel(_remeasured(m, final.train, pos_noise, speed_noise, q, rng)) for m in models]
    at_model = mean_error_pct(synthetic, final.train)
    # calibrated again from the nominal parameters, the selected effects kept as they are
    base = nominal.replace(effects=final.train.effects, curve_resistance_k_m=final.train.curve_resistance_k_m)
    refit = identify(synthetic, base, calibration, max_iter=20)
    # the refit's error is in-sample (it fits some of the noise); the model that made the runs leaves
    # what a perfect model leaves on new runs: the larger of the two
    reproduction = max(mean_error_pct(synthetic, refit.train), at_model)
    counted = None if repeat is None else min(repeat, repeatability_cap * reproduction)
    floor = max(c for c in (meter, counted, reproduction) if c is not None)
    if repeat is None:
        notes.append("no journey was run twice: repeatability not estimated")
    elif repeat > counted:
        notes.append(f"runs of one journey differ by {repeat:.3f} %, more than {repeatability_cap:g} x the "
                     f"reproduction error ({reproduction:.3f} %): noise the recorder model lacks, or a model "
                     f"error that depends on the driving; counted as {counted:.3f} %")
    return NoiseFloor(q, meter, repeat, journeys, reproduction, at_model, pos_noise, speed_noise, floor, factor,
                      counted, factor * floor, notes)

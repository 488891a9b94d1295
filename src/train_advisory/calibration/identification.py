"""Calibration on measured runs (Nespoulous et al. 2021, §2.3): error metric, sensitivity and
identification of the energy model's parameters, regularised toward the nominal values.

- The error of a model on a run (the paper's metric): the cumulative net energy of the model on
  the measured trajectory (:mod:`train_advisory.calibration.inverse`) and the meter's, both sampled along the
  position every ``SAMPLE_SPACING_M``; ``|E_sim - E_meas|_2 / |E_meas|_2``. Over runs: the mean, in %.
- Sensitivity: the change of the simulated energy of the runs when each of the 11 parameters
  moves by ±10 %.
- Identification: the 8 calibration parameters minimise ``sum_runs err^2 + weight sum_i x_i^2``,
  with ``theta_i = theta_i,nominal (1 + prior_i x_i)``: the second term is the compromise against
  over-fitting (parameters move from the nominal only as far as the data insist).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from train_advisory.calibration.effects import EffectCandidate
from train_advisory.calibration.fitting import FitResult, least_squares
from train_advisory.calibration.inverse import Kinematics, net_energy_at, smooth_kinematics
from train_advisory.io.measured_run import MeasuredRun
from train_advisory.model.train import Davis, LinearEfficiency, Train
from train_advisory.sim.simulator import Simulator, effect_params, model_params

SAMPLE_SPACING_M = 100.0

CALIBRATED = ("a_n", "b_n_per_mps", "c_n_per_mps2", "a_eta", "b_eta", "c_eta", "d_eta", "aux_power_w")
SENSITIVITY = CALIBRATED + ("curve_resistance_k_m", "traction_efficiency_factor", "recovery_efficiency_factor")
DESCRIPTIONS = {
    "a_n": "Davis A (N)", "b_n_per_mps": "Davis B (N/(m/s))", "c_n_per_mps2": "Davis C (N/(m/s)^2)",
    "a_eta": "traction efficiency slope a (1/W)", "b_eta": "traction efficiency intercept b",
    "c_eta": "recovery efficiency slope c (1/W)", "d_eta": "recovery efficiency intercept d",
    "aux_power_w": "auxiliary power (W)", "curve_resistance_k_m": "curve coefficient k (m)",
    "traction_efficiency_factor": "traction efficiency correction", "recovery_efficiency_factor":
    "recovery efficiency correction",
}


def get_parameter(train: Train, name: str) -> float:
    d, et, er = train.davis, train.traction_efficiency, train.recovery_efficiency
    return {
        "a_n": d.a_n, "b_n_per_mps": d.b_n_per_mps, "c_n_per_mps2": d.c_n_per_mps2,
        "a_eta": et.slope_per_w, "b_eta": et.intercept, "c_eta": er.slope_per_w, "d_eta": er.intercept,
        "aux_power_w": train.aux_power_w, "curve_resistance_k_m": train.curve_resistance_k_m,
        "traction_efficiency_factor": train.traction_efficiency_factor,
        "recovery_efficiency_factor": train.recovery_efficiency_factor,
    }[name]


def parameters_of(train: Train, names=CALIBRATED) -> dict[str, float]:
    return {n: float(get_parameter(train, n)) for n in names}


def with_parameters(train: Train, values: dict[str, float]) -> Train:
    """A copy of ``train`` with some of the SENSITIVITY parameters changed."""
    v = {n: float(values.get(n, get_parameter(train, n))) for n in SENSITIVITY}
    return train.replace(
        davis=Davis(v["a_n"], v["b_n_per_mps"], v["c_n_per_mps2"]),
        traction_efficiency=LinearEfficiency(v["a_eta"], v["b_eta"]),
        recovery_efficiency=LinearEfficiency(v["c_eta"], v["d_eta"]),
        aux_power_w=v["aux_power_w"], curve_resistance_k_m=v["curve_resistance_k_m"],
        traction_efficiency_factor=v["traction_efficiency_factor"],
        recovery_efficiency_factor=v["recovery_efficiency_factor"],
    )


class RunModel:
    """A measured run prepared for fast comparisons: smoothed kinematics, its track profile (with
    the run's wind), the sample instants along the position and the meter there."""

    def __init__(self, run: MeasuredRun, spacing_m: float = SAMPLE_SPACING_M):
        self.run = run
        self.kin: Kinematics = smooth_kinematics(run)
        self.sim = Simulator(run.line, run.train, run.wind)
        s = np.maximum.accumulate(self.kin.position_m)
        start, end = s[0] + 0.5 * spacing_m, s[-1] - 1.0
        if end <= start:
            raise ValueError(f"{run.bag}: the train hardly moved ({s[-1] - s[0]:.0f} m)")
        self.sample_position_m = np.arange(start, end, spacing_m)
        ramp = s + 1e-9 * np.arange(len(s))   # strictly increasing for the first-passage times
        self.sample_t_s = np.interp(self.sample_position_m, ramp, self.kin.t_s)
        dt = self.kin.dt_s
        x = self.sample_t_s / dt
        self._idx = np.minimum(np.floor(x).astype(np.int64), len(self.kin.t_s) - 2)
        self._frac = x - self._idx
        self._out = np.zeros(len(self._idx))

    @property
    def run_id(self) -> str:
        return self.run.run_id

    def measured_at(self, meter_delay_s: float = 0.0) -> np.ndarray:
        """The meter's net energy at the sample instants, since the start; a meter lagging by
        ``meter_delay_s`` shows at ``t + delay`` what was true at t."""
        t, net = self.run.meter_t_s, self.run.net_j
        return np.interp(self.sample_t_s + meter_delay_s, t, net) - np.interp(meter_delay_s, t, net)

    def train_for(self, train: Train) -> Train:
        return train.with_mass(self.run.train.mass_kg)

    def simulated_at(self, train: Train) -> np.ndarray:
        run_train = self.train_for(train)
        k = self.kin
        net_energy_at(model_params(run_train), effect_params(run_train), self.sim.profile.cells, k.position_m,
                      k.speed_mps, k.accel_mps2, k.dt_s, self._idx, self._frac, self._out)
        return self._out.copy()

    def residual(self, train: Train) -> np.ndarray:
        """(E_sim - E_meas) / |E_meas| at the samples: its norm is the run's relative error."""
        meas = self.measured_at(train.effects.meter_delay_s)
        return (self.simulated_at(train) - meas) / max(float(np.linalg.norm(meas)), 1.0)

    def error(self, train: Train) -> float:
        return float(np.linalg.norm(self.residual(train)))


def prepare(runs: list[MeasuredRun]) -> list[RunModel]:
    return [RunModel(r) for r in runs]


def errors_pct(models: list[RunModel], train: Train) -> dict[str, float]:
    return {m.run_id: 100.0 * m.error(train) for m in models}


def mean_error_pct(models: list[RunModel], train: Train) -> float:
    return float(np.mean([m.error(train) for m in models]) * 100.0) if models else float("nan")


# -- sensitivity ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SensitivityRow:
    parameter: str
    nominal: float
    minus_pct: float   # change of the total simulated energy of the runs at -step, %
    plus_pct: float    # ... at +step

    @property
    def magnitude_pct(self) -> float:
        return max(abs(self.minus_pct), abs(self.plus_pct))


def sensitivity(models: list[RunModel], train: Train, step: float = 0.10) -> list[SensitivityRow]:
    """Total simulated net energy of the runs (at their arrival) for each parameter at ±step."""
    def total(tr: Train) -> float:
        return float(sum(m.simulated_at(tr)[-1] for m in models))

    base = total(train)
    rows = []
    for name in SENSITIVITY:
        value = get_parameter(train, name)
        minus = total(with_parameters(train, {name: value * (1 - step)}))
        plus = total(with_parameters(train, {name: value * (1 + step)}))
        rows.append(SensitivityRow(name, value, 100 * (minus / base - 1), 100 * (plus / base - 1)))
    return rows


# -- identification ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class CalibrationSettings:
    """How far each parameter may plausibly move (relative prior spread) and how strongly the fit
    is pulled back to the nominal value (``regularisation``: the cost of one prior spread, in
    units of squared relative energy error summed over runs)."""

    prior: dict = field(default_factory=lambda: {
        "a_n": 0.3, "b_n_per_mps": 0.3, "c_n_per_mps2": 0.2, "a_eta": 0.5, "b_eta": 0.05,
        "c_eta": 0.5, "d_eta": 0.1, "aux_power_w": 0.3})
    regularisation: float = 1e-5
    bound_sd: float = 3.0      # no parameter leaves nominal * (1 +- bound_sd * prior)


@dataclass(frozen=True)
class Identification:
    train: Train                     # the nominal train with identified values (and effects)
    values: dict[str, float]         # the calibrated parameters
    effect_values: dict[str, dict[str, float]]   # effect id -> its parameters
    fit: FitResult


def identify(models: list[RunModel], nominal: Train, settings: CalibrationSettings | None = None,
             effects: tuple[EffectCandidate, ...] = (), start: Identification | None = None,
             max_iter: int = 40) -> Identification:
    """Fit the 8 calibration parameters (and the parameters of ``effects``) on ``models``."""
    settings = settings or CalibrationSettings()
    names = CALIBRATED
    theta0 = np.array([get_parameter(nominal, n) for n in names])
    prior = np.array([settings.prior[n] for n in names])
    eff_params = [(c, p) for c in effects for p in c.parameters]
    n_base = len(names)
    lam = np.sqrt(settings.regularisation)

    def build(x: np.ndarray) -> Train:
        train = with_parameters(nominal, dict(zip(names, theta0 * (1.0 + prior * x[:n_base]))))
        for c in effects:
            vals = {p.name: float(p.start + p.scale * x[n_base + i])
                    for i, (cc, p) in enumerate(eff_params) if cc is c}
            train = c.apply(train, vals)
        return train

    def residuals(x: np.ndarray) -> np.ndarray:
        train = build(x)
        return np.concatenate([m.residual(train) for m in models] + [lam * x[:n_base]])

    lo = np.concatenate([np.full(n_base, -settings.bound_sd), [(p.lower - p.start) / p.scale for _, p in eff_params]])
    hi = np.concatenate([np.full(n_base, settings.bound_sd), [(p.upper - p.start) / p.scale for _, p in eff_params]])
    # efficiency intercepts must keep eta <= 1: bound b and d from above
    for j, n in enumerate(names):
        if n in ("b_eta", "d_eta") and theta0[j] > 0:
            hi[j] = min(hi[j], (0.99 / theta0[j] - 1.0) / prior[j])
    x0 = np.zeros(len(lo))
    if start is not None:
        for j, n in enumerate(names):
            x0[j] = (start.values[n] / theta0[j] - 1.0) / prior[j]
        for i, (c, p) in enumerate(eff_params):
            if c.id in start.effect_values:
                x0[n_base + i] = (start.effect_values[c.id][p.name] - p.start) / p.scale
    fit = least_squares(residuals, np.clip(x0, lo, hi), lo, hi, max_iter=max_iter)
    train = build(fit.x)
    values = dict(zip(names, (theta0 * (1.0 + prior * fit.x[:n_base])).tolist()))
    effect_values: dict[str, dict[str, float]] = {}
    for i, (c, p) in enumerate(eff_params):
        effect_values.setdefault(c.id, {})[p.name] = float(p.start + p.scale * fit.x[n_base + i])
    return Identification(train, values, effect_values, fit)

"""Calibration on measured runs (Nespoulous et al. 2021, §2.3): error metric, sensitivity and
identification of the energy model's parameters, regularised toward the nominal values.

- The error of a model on a run (the paper's metric): the cumulative net energy of the model on
  the measured trajectory (:mod:`train_advisory.calibration.inverse`) and the meter's, both sampled along the
  position every ``SAMPLE_SPACING_M``; ``|E_sim - E_meas|_2 / |E_meas|_2``. Over runs: the mean, in %.
- Sensitivity: the change of the simulated energy of the runs when each of the 11 parameters
  moves by ±10 %.
- Identification: the 8 calibration parameters minimise ``sum_runs err^2 + weight sum_i x_i^2``,
  with ``theta_i = theta_i,nominal (1 + prior_i x_i)``: the second term is the compromise against
  over-fitting (parameters move from the nominal only as far as the data insist). The fit's own
  coordinates for each efficiency line are its values at zero and at full power, boxed within
  ``efficiency_range``: the line stays in (0, 1] over the train's whole power range by
  construction, and the calibrated train file passes the loader (:class:`_Coordinates`).
- Uncertainty: the parameters' covariance from the Jacobian at the optimum, in physical units
  (:attr:`Identification.std`, :meth:`Identification.strong_correlations`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from train_advisory.calibration.effects import EffectCandidate
from train_advisory.calibration.fitting import FitResult, correlation, least_squares, standard_deviations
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
        net_energy_at(model_params(run_train), effect_params(run_train, self.sim.line.direction),
                      self.sim.profile.cells, k.position_m,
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
# The efficiency lines the fit may reach: within (0, 1] at both ends of the train's power range
# (a line is then inside over the whole range). The margin under 1 keeps a*P_max + b <= 1 after
# rounding, so the train loader accepts the calibrated file.
ETA_RANGE = (0.05, 1.0 - 1e-12)
EFFICIENCY_PAIRS = (("a_eta", "b_eta", "traction"), ("c_eta", "d_eta", "recovery"))   # slope, intercept
CORRELATION_REPORTED = 0.8   # |rho| from which a pair of parameters is reported as trading


@dataclass(frozen=True)
class CalibrationSettings:
    """How far each parameter may plausibly move (relative prior spread) and how strongly the fit
    is pulled back to the nominal value (``regularisation``: the cost of one prior spread, in
    units of squared relative energy error summed over runs).

    ``efficiency_range``: each efficiency line stays within it at zero and at the train's full
    power (traction: ``traction.max_power_w``, recovery: ``electric_brake.max_power_w``).
    ``independent_sample_m``: one independent residual per this much of line, for the
    parameters' covariance (the cumulative-energy residual is strongly correlated along a run;
    the effect search's BIC makes the same assumption)."""

    prior: dict = field(default_factory=lambda: {
        "a_n": 0.3, "b_n_per_mps": 0.3, "c_n_per_mps2": 0.2, "a_eta": 0.5, "b_eta": 0.05,
        "c_eta": 0.5, "d_eta": 0.1, "aux_power_w": 0.3})
    regularisation: float = 1e-5
    bound_sd: float = 3.0      # no parameter leaves nominal * (1 +- bound_sd * prior)
    efficiency_range: tuple[float, float] = ETA_RANGE
    independent_sample_m: float = 2000.0


@dataclass(frozen=True)
class Identification:
    train: Train                     # the nominal train with identified values (and effects)
    values: dict[str, float]         # the calibrated parameters
    effect_values: dict[str, dict[str, float]]   # effect id -> its parameters
    fit: FitResult
    names: tuple[str, ...] = ()      # the fitted parameters: CALIBRATED, then the effects' (their field names)
    covariance: np.ndarray | None = None   # of ``names``, physical units

    @property
    def std(self) -> dict[str, float]:
        """Standard deviation of each fitted parameter, physical units (from the Jacobian at the optimum)."""
        if self.covariance is None:
            return {}
        return dict(zip(self.names, standard_deviations(self.covariance).tolist()))

    @property
    def correlation(self) -> np.ndarray | None:
        return None if self.covariance is None else correlation(self.covariance)

    def strong_correlations(self, threshold: float = CORRELATION_REPORTED) -> list[tuple[str, str, float]]:
        """The pairs of parameters that trade, ``|rho| >= threshold``, strongest first."""
        rho = self.correlation
        if rho is None:
            return []
        pairs = [(self.names[i], self.names[j], float(rho[i, j])) for i in range(len(self.names))
                 for j in range(i + 1, len(self.names)) if abs(rho[i, j]) >= threshold]
        return sorted(pairs, key=lambda p: -abs(p[2]))


class _Coordinates:
    """The fit's variables ``z`` and their affine map to the physical parameters, ``theta = theta_0 + M z``.

    Davis A, B, C and P_aux: ``theta = theta_0 (1 + prior z)`` (z is the relative change in prior
    spreads). Each efficiency line ``eta(P) = s P + i`` is fitted by its values at both ends of the
    power range: ``i = eta(0)`` (z = the intercept's change in prior spreads, as for the others) and
    ``eta(P_max)`` (z = its change in units of ``|s_0| prior_s P_max``), so the box bounds on z keep
    the line within ``efficiency_range`` over the whole range, exactly, as constraints of the fit.
    The regularisation still pays for the relative changes of the slope and the intercept
    (:meth:`prior_x`), a linear function of z: the objective is the paper's."""

    def __init__(self, nominal: Train, settings: CalibrationSettings, eff_params):
        names = CALIBRATED
        n = len(names)
        theta0 = np.array([get_parameter(nominal, k) for k in names])
        prior = np.array([settings.prior[k] for k in names])
        sd = settings.bound_sd
        sigma = theta0 * prior                  # one prior spread, physical (signed)
        self.theta0 = theta0
        self.m = np.diag(sigma)
        self.to_x = np.eye(n)                   # x (relative change in prior spreads) = to_x z
        self.lo, self.hi = np.full(n, -sd), np.full(n, sd)
        for j, k in enumerate(names):           # Davis, auxiliaries: never negative (the loader's rule)
            if k not in ("a_eta", "b_eta", "c_eta", "d_eta") and sigma[j] > 0:
                self.lo[j] = max(self.lo[j], -theta0[j] / sigma[j])
        eta_lo, eta_hi = settings.efficiency_range
        for slope, intercept, label in EFFICIENCY_PAIRS:
            ja, jb = names.index(slope), names.index(intercept)
            p_max = (nominal.traction.max_power_w if label == "traction" else nominal.electric_brake.max_power_w)
            s0, i0 = theta0[ja], theta0[jb]
            sig_i = abs(sigma[jb]) if sigma[jb] != 0 else 1e-3
            if p_max <= 0:                      # no power range (no electric brake): the intercept alone
                self.lo[ja], self.hi[ja] = -sd, sd
                self.lo[jb] = max(-sd, (eta_lo - i0) / sig_i)
                self.hi[jb] = min(sd, (eta_hi - i0) / sig_i)
                self.m[jb, jb] = sig_i
                continue
            sig_s = abs(sigma[ja]) if sigma[ja] != 0 else sig_i / p_max
            sig_end = sig_s * p_max             # the unit of eta(P_max)
            end0 = s0 * p_max + i0
            self.m[jb, :] = 0.0
            self.m[jb, jb] = sig_i
            self.m[ja, :] = 0.0
            self.m[ja, ja] = sig_end / p_max
            self.m[ja, jb] = -sig_i / p_max
            # x_slope = (s - s0) / sigma_s, signed as theta_0 (1 + prior x)
            sig_s_signed = sigma[ja] if sigma[ja] != 0 else sig_s
            self.to_x[ja, :] = self.m[ja, :] / sig_s_signed
            self.to_x[jb, :] = self.m[jb, :] / (sigma[jb] if sigma[jb] != 0 else sig_i)
            # bounds: the intercept as before, inside the range; the end value where the old box's
            # corners could take it, inside the range
            self.lo[jb] = max(-sd, (eta_lo - i0) / sig_i)
            self.hi[jb] = min(sd, (eta_hi - i0) / sig_i)
            reach = sd * (sig_s * p_max + sig_i)
            self.lo[ja] = (max(end0 - reach, eta_lo) - end0) / sig_end
            self.hi[ja] = (min(end0 + reach, eta_hi) - end0) / sig_end
            if not (self.lo[jb] < self.hi[jb] and self.lo[ja] < self.hi[ja]):
                raise ValueError(f"the nominal {label} efficiency ({i0:.3f} at 0 W, {end0:.3f} at "
                                 f"{p_max / 1e3:.0f} kW) leaves no room within {eta_lo:g}-{eta_hi:g}")
        # the effects' parameters: p = start + scale z
        k = len(eff_params)
        self.n_base = n
        self.names = tuple(names) + tuple(p.name for _, p in eff_params)
        full = np.zeros((n + k, n + k))
        full[:n, :n] = self.m
        for i, (_, p) in enumerate(eff_params):
            full[n + i, n + i] = p.scale
        self.m_full = full
        self.offset = np.concatenate([theta0, [p.start for _, p in eff_params]])
        self.lo = np.concatenate([self.lo, [(p.lower - p.start) / p.scale for _, p in eff_params]])
        self.hi = np.concatenate([self.hi, [(p.upper - p.start) / p.scale for _, p in eff_params]])

    def physical(self, z: np.ndarray) -> np.ndarray:
        return self.offset + self.m_full @ z

    def prior_x(self, z: np.ndarray) -> np.ndarray:
        return self.to_x @ z[:self.n_base]

    def z_of(self, theta: np.ndarray) -> np.ndarray:
        return np.linalg.lstsq(self.m_full, theta - self.offset, rcond=None)[0]


def identify(models: list[RunModel], nominal: Train, settings: CalibrationSettings | None = None,
             effects: tuple[EffectCandidate, ...] = (), start: Identification | None = None,
             max_iter: int = 40) -> Identification:
    """Fit the 8 calibration parameters (and the parameters of ``effects``) on ``models``."""
    settings = settings or CalibrationSettings()
    names = CALIBRATED
    eff_params = [(c, p) for c in effects for p in c.parameters]
    coords = _Coordinates(nominal, settings, eff_params)
    n_base = len(names)
    lam = np.sqrt(settings.regularisation)

    def build(z: np.ndarray) -> tuple[Train, np.ndarray]:
        theta = coords.physical(z)
        train = with_parameters(nominal, dict(zip(names, theta[:n_base].tolist())))
        for c in effects:
            vals = {p.name: float(theta[n_base + i]) for i, (cc, p) in enumerate(eff_params) if cc is c}
            train = c.apply(train, vals)
        return train, theta

    def residuals(z: np.ndarray) -> np.ndarray:
        train, _ = build(z)
        return np.concatenate([m.residual(train) for m in models] + [lam * coords.prior_x(z)])

    z0 = np.zeros(len(coords.lo))
    if start is not None:
        theta_start = coords.offset.copy()
        for j, n in enumerate(names):
            theta_start[j] = start.values[n]
        for i, (c, p) in enumerate(eff_params):
            if c.id in start.effect_values:
                theta_start[n_base + i] = start.effect_values[c.id][p.name]
        z0 = coords.z_of(theta_start)
    fit = least_squares(residuals, np.clip(z0, coords.lo, coords.hi), coords.lo, coords.hi, max_iter=max_iter)
    train, theta = build(fit.x)
    values = dict(zip(names, theta[:n_base].tolist()))
    effect_values: dict[str, dict[str, float]] = {}
    for i, (c, p) in enumerate(eff_params):
        effect_values.setdefault(c.id, {})[p.name] = float(theta[n_base + i])
    # covariance: s^2 (J^T J)^-1 in z, s^2 the data residual per independent sample, then physical
    data = fit.residual[:-n_base] if n_base else fit.residual
    n_independent = sum(max((m.sample_position_m[-1] - m.sample_position_m[0]) / settings.independent_sample_m, 1.0)
                        for m in models)
    s2 = float(data @ data) / max(n_independent - len(fit.x), 1.0)
    cov = coords.m_full @ fit.covariance(s2) @ coords.m_full.T
    return Identification(train, values, effect_values, fit, coords.names, cov)

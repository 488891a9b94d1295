"""What a plan's execution is uncertain about: the train's parameters as calibrated and the driver.

    uncertainty = ParameterUncertainty.load("out/cal/report.json")   # calibrate's report
    draws = draw(uncertainty, train, n=500, seed=1, driver=DriverModel(reaction_delay_s=1.0))
    draws.train(i)                                                    # the i-th drawn train

- **Parameters** (:class:`ParameterUncertainty`): the standard deviations and the correlation
  matrix of the parameters ``train-advisory calibrate`` fitted (``report.json``
  ``parameters.std_with_effects``, the final model's, effect parameters included, or ``std``
  where the report has no final model's, and ``parameters.correlation_matrix``; nothing else of
  the report is read). Their names are those the report writes: Davis ``a_n``, ``b_n_per_mps``,
  ``c_n_per_mps2``, the efficiency lines ``a_eta``, ``b_eta`` (traction slope, intercept),
  ``c_eta``, ``d_eta`` (recovery), ``aux_power_w``, ``curve_resistance_k_m`` and the fields of
  :class:`~train_advisory.model.train.ModelEffects` (``tunnel_extra_c_n_per_mps2``,
  ``mass_offset_kg``, ...).
- **Draws** (:func:`draw`): ``n`` parameter sets from the multivariate normal with that
  covariance, centred on the planning train's own values (plan with the calibrated train for the
  centre and the spread to belong together), by the Cholesky factor of the correlation matrix
  (with a jitter of 1e-10 on its diagonal: a correlation matrix that is only semidefinite has
  none); each set is clipped to the physical ranges (:data:`PHYSICAL_RANGES`; each efficiency line
  kept within [0.05, 1] at 0 W and at the train's full power, as calibration fits it) and
  :attr:`Draws.clipped` counts the sets that were. Seeded: one seed gives the same draws.
- **Driver** (:class:`DriverModel`): each draw gets its own reaction delay, uniform on [0, 2 x the
  model's mean]; how the Monte Carlo uses it: :mod:`train_advisory.planning.on_time`.

Bad input is an InputError naming the file and the field: a std missing, NaN, infinite (the runs
do not determine the parameter: it cannot be drawn) or negative; a correlation matrix that is not
square over the names, not symmetric, without a unit diagonal, with entries outside [-1, 1] or not
positive semidefinite; a parameter name the simulator does not know.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from train_advisory.errors import InputError
from train_advisory.io.checker import read_input
from train_advisory.model.train import Davis, LinearEfficiency, ModelEffects, Train

# the names a calibration report may give: the train's own parameters, then its effects' fields
TRAIN_PARAMETERS = ("a_n", "b_n_per_mps", "c_n_per_mps2", "a_eta", "b_eta", "c_eta", "d_eta", "aux_power_w",
                    "curve_resistance_k_m")
EFFECT_PARAMETERS = tuple(f.name for f in dataclasses.fields(ModelEffects))
KNOWN_PARAMETERS = TRAIN_PARAMETERS + EFFECT_PARAMETERS

# where a drawn value is clipped to (lower, upper); None: unbounded. The efficiency lines are
# clipped by their values at 0 W and at full power (ETA_RANGE), not here.
PHYSICAL_RANGES: dict[str, tuple[float | None, float | None]] = {
    "a_n": (0.0, None), "b_n_per_mps": (0.0, None), "c_n_per_mps2": (0.0, None), "aux_power_w": (0.0, None),
    "curve_resistance_k_m": (0.0, None), "tunnel_extra_c_n_per_mps2": (0.0, None),
    "aux_per_traction_power": (0.0, 1.0), "regen_max_power_w": (0.0, None), "adhesion_max_force_n": (1.0, None),
}
ETA_RANGE = (0.05, 1.0)
MASS_OFFSET_FLOOR = -0.5        # of the declared mass: a drawn offset never takes more than half of it
SYMMETRY_TOLERANCE = 1e-6
PSD_TOLERANCE = 1e-8            # the least eigenvalue a correlation matrix may have
CHOLESKY_JITTER = 1e-10
MAX_DRAWS = 100_000
MAX_REACTION_DELAY_S = 10.0


@dataclass(frozen=True)
class ParameterUncertainty:
    """Standard deviations (physical units, in the order of ``names``) and their correlation
    matrix; checked at construction (InputError naming ``source`` and the field)."""

    names: tuple[str, ...]
    std: np.ndarray
    correlation: np.ndarray
    source: str = "parameter uncertainty"
    std_field: str = "parameters.std_with_effects"     # where the std came from, for the messages
    # the report's calibrated values of ``names`` (``parameters.with_effects``), where it gives them:
    # not the draws' centre, a check of it (:meth:`far_from`)
    calibrated: dict[str, float] | None = None

    def __post_init__(self):
        names, src = tuple(self.names), self.source
        std = np.asarray(self.std, dtype=float).reshape(-1)
        rho = np.asarray(self.correlation, dtype=float)
        rho_field = "parameters.correlation_matrix.rho"
        for name in names:
            if name not in KNOWN_PARAMETERS:
                raise InputError(src, "parameters.correlation_matrix.names",
                                 f"unknown parameter {name!r} (known: {', '.join(KNOWN_PARAMETERS)})")
        if len(set(names)) != len(names):
            raise InputError(src, "parameters.correlation_matrix.names", "a parameter is named twice")
        if not names:
            raise InputError(src, "parameters.correlation_matrix.names", "names no parameter")
        if std.shape != (len(names),):
            raise InputError(src, self.std_field, f"{std.size} standard deviations for {len(names)} parameters")
        for name, s in zip(names, std):
            where = f"{self.std_field}.{name}"
            if math.isnan(s):
                raise InputError(src, where, "is NaN")
            if math.isinf(s):
                raise InputError(src, where, "is infinite: the runs do not determine the parameter, it cannot be "
                                             "drawn")
            if s < 0:
                raise InputError(src, where, f"must be >= 0, got {s:g}")
        if rho.shape != (len(names), len(names)):
            raise InputError(src, rho_field, f"must be a {len(names)} x {len(names)} matrix (one row and column "
                                             f"per name), got shape {rho.shape}")
        if not np.all(np.isfinite(rho)):
            raise InputError(src, rho_field, "must hold finite numbers")
        asym = float(np.max(np.abs(rho - rho.T)))
        if asym > SYMMETRY_TOLERANCE:
            i, j = np.unravel_index(int(np.argmax(np.abs(rho - rho.T))), rho.shape)
            raise InputError(src, rho_field, f"is not symmetric: [{i}][{j}] = {rho[i, j]:g} but [{j}][{i}] = "
                                             f"{rho[j, i]:g}")
        if np.max(np.abs(np.diag(rho) - 1.0)) > SYMMETRY_TOLERANCE:
            raise InputError(src, rho_field, "its diagonal must be 1 (a correlation matrix)")
        if np.max(np.abs(rho)) > 1.0 + SYMMETRY_TOLERANCE:
            raise InputError(src, rho_field, "has a correlation outside [-1, 1]")
        least = float(np.min(np.linalg.eigvalsh(0.5 * (rho + rho.T))))
        if least < -PSD_TOLERANCE:
            raise InputError(src, rho_field, f"is not positive semidefinite (least eigenvalue {least:.3g}): no "
                                             f"covariance has these correlations")
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "std", std)
        object.__setattr__(self, "correlation", 0.5 * (rho + rho.T))

    @property
    def covariance(self) -> np.ndarray:
        return self.correlation * np.outer(self.std, self.std)

    def far_from(self, train: Train, sigmas: float = 3.0) -> list[tuple[str, float]]:
        """The parameters whose value in ``train`` lies more than ``sigmas`` standard deviations
        from the calibrated one, with the distance in standard deviations, farthest first: the
        draws are centred on ``train``, so these say it is not the train the report calibrated."""
        if not self.calibrated:
            return []
        far = []
        for name, s in zip(self.names, self.std):
            if name in self.calibrated and s > 0:
                z = (parameter_value(train, name) - self.calibrated[name]) / s
                if math.isfinite(z) and abs(z) > sigmas:
                    far.append((name, float(z)))
        return sorted(far, key=lambda p: -abs(p[1]))

    @staticmethod
    def load(path: str | Path) -> ParameterUncertainty:
        """From ``train-advisory calibrate``'s ``report.json`` (or a file with the same
        ``parameters`` fields: ``std_with_effects`` or ``std``, and ``correlation_matrix``)."""
        data, check = read_input(Path(path), "json")
        params = check.mapping(check.get(data, "parameters", ""), "parameters")
        std_key = "std_with_effects" if params.get("std_with_effects") is not None else "std"
        std_field = f"parameters.{std_key}"
        std_map = check.mapping(check.get(params, std_key, "parameters"), std_field)
        matrix = check.mapping(check.get(params, "correlation_matrix", "parameters"),
                               "parameters.correlation_matrix")
        names = check.strings(check.get(matrix, "names", "parameters.correlation_matrix"),
                              "parameters.correlation_matrix.names", nonempty=True)
        rho_raw = matrix.get("rho")
        if rho_raw is None:
            check.fail("parameters.correlation_matrix.rho", "missing (the fit gave no covariance)")
        rows = check.list(rho_raw, "parameters.correlation_matrix.rho", what="rows")
        rho = []
        for i, row in enumerate(rows):
            items = check.list(row, f"parameters.correlation_matrix.rho[{i}]", what="numbers")
            for j, x in enumerate(items):
                if isinstance(x, bool) or not isinstance(x, (int, float)):
                    check.fail(f"parameters.correlation_matrix.rho[{i}][{j}]", f"must be a number, got {x!r}")
            rho.append([float(x) for x in items])
        if len({len(r) for r in rho}) > 1:
            check.fail("parameters.correlation_matrix.rho", "rows of different lengths")
        std = []
        for name in names:
            if std_map.get(name) is None:
                check.fail(f"{std_field}.{name}", "missing: every parameter of the correlation matrix needs its std")
            s = std_map[name]
            if isinstance(s, bool) or not isinstance(s, (int, float)):
                check.fail(f"{std_field}.{name}", f"must be a number, got {s!r}")
            std.append(float(s))
        values = params.get("with_effects") if std_key == "std_with_effects" else params.get("identified")
        calibrated = None
        if isinstance(values, dict):
            calibrated = {k: float(v) for k, v in values.items()
                          if k in names and isinstance(v, (int, float)) and not isinstance(v, bool)}
        return ParameterUncertainty(tuple(names), np.array(std), np.array(rho, dtype=float).reshape(len(rho), -1),
                                    source=str(path), std_field=std_field, calibrated=calibrated)


@dataclass(frozen=True)
class DriverModel:
    """A person following the plan: acts on each change of command ``reaction_delay_s`` late on
    average (each draw's delay uniform on [0, 2 x this]), and holds a speed within
    ``speed_band_mps`` of the advised one (the band of :class:`~train_advisory.sim.driver.AdviceFollower`,
    within which the follower applies the advised command unchanged)."""

    reaction_delay_s: float = 1.0
    speed_band_mps: float = 0.5

    def __post_init__(self):
        for name, high in (("reaction_delay_s", MAX_REACTION_DELAY_S), ("speed_band_mps", 10.0)):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and 0.0 <= value <= high):
                raise InputError("driver model", name, f"must be within [0, {high:g}], got {value!r}")


@dataclass(frozen=True)
class Draws:
    """``n`` drawn parameter sets (``values[i]`` in the order of ``names``, clipped) around
    ``centre``, and each draw's reaction delay."""

    centre: Train
    names: tuple[str, ...]
    values: np.ndarray                 # (n, len(names)), physical units
    reaction_delay_s: np.ndarray       # (n,)
    clipped: int                       # sets with at least one value clipped to its physical range
    seed: int
    driver: DriverModel

    @property
    def n(self) -> int:
        return len(self.reaction_delay_s)

    def train(self, i: int) -> Train:
        """The centre train with the ``i``-th set's values."""
        return with_values(self.centre, dict(zip(self.names, self.values[i].tolist())))


def parameter_value(train: Train, name: str) -> float:
    """One of :data:`KNOWN_PARAMETERS` of ``train``."""
    d, et, er = train.davis, train.traction_efficiency, train.recovery_efficiency
    own = {"a_n": d.a_n, "b_n_per_mps": d.b_n_per_mps, "c_n_per_mps2": d.c_n_per_mps2, "a_eta": et.slope_per_w,
           "b_eta": et.intercept, "c_eta": er.slope_per_w, "d_eta": er.intercept, "aux_power_w": train.aux_power_w,
           "curve_resistance_k_m": train.curve_resistance_k_m}
    if name in own:
        return float(own[name])
    return float(getattr(train.effects, name))


def with_values(train: Train, values: dict[str, float]) -> Train:
    """A copy of ``train`` with some of :data:`KNOWN_PARAMETERS` changed (unclipped)."""
    v = {n: float(values.get(n, parameter_value(train, n))) for n in TRAIN_PARAMETERS}
    effects = {n: float(values[n]) for n in EFFECT_PARAMETERS if n in values}
    return train.replace(davis=Davis(v["a_n"], v["b_n_per_mps"], v["c_n_per_mps2"]),
                         traction_efficiency=LinearEfficiency(v["a_eta"], v["b_eta"]),
                         recovery_efficiency=LinearEfficiency(v["c_eta"], v["d_eta"]),
                         aux_power_w=v["aux_power_w"], curve_resistance_k_m=v["curve_resistance_k_m"],
                         effects=train.effects.replace(**effects))


def _clip(train: Train, names: tuple[str, ...], values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``values`` (n, k) clipped to the physical ranges, and which rows were."""
    out = values.copy()
    for j, name in enumerate(names):
        lo, hi = PHYSICAL_RANGES.get(name, (None, None))
        if name == "mass_offset_kg":
            lo = MASS_OFFSET_FLOOR * train.mass_kg
        out[:, j] = np.clip(out[:, j], -np.inf if lo is None else lo, np.inf if hi is None else hi)
    for slope, intercept, p_max in (("a_eta", "b_eta", train.traction.max_power_w),
                                    ("c_eta", "d_eta", train.electric_brake.max_power_w)):
        if slope not in names and intercept not in names:
            continue
        s = out[:, names.index(slope)] if slope in names else np.full(len(out), parameter_value(train, slope))
        i = (out[:, names.index(intercept)] if intercept in names
             else np.full(len(out), parameter_value(train, intercept)))
        i2 = np.clip(i, *ETA_RANGE)
        s2 = s
        if p_max > 0:
            end = s * p_max + i2
            end2 = np.clip(end, *ETA_RANGE)
            s2 = np.where((end2 != end) | (i2 != i), (end2 - i2) / p_max, s)
        if slope in names:
            out[:, names.index(slope)] = s2
        if intercept in names:
            out[:, names.index(intercept)] = i2
    changed = np.any(out != values, axis=1)
    return out, changed


def draw(uncertainty: ParameterUncertainty, train: Train, n: int = 500, *, seed: int = 0,
         driver: DriverModel = DriverModel()) -> Draws:
    """``n`` parameter sets around ``train``'s values (multivariate normal, Cholesky of the
    covariance, clipped) and ``n`` reaction delays, from ``seed``."""
    if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= MAX_DRAWS:
        raise InputError("draws", "n", f"must be a whole number from 1 to {MAX_DRAWS}, got {n!r}")
    rng = np.random.default_rng(seed)
    k = len(uncertainty.names)
    chol = np.linalg.cholesky(uncertainty.correlation + CHOLESKY_JITTER * np.eye(k))
    z = rng.standard_normal((n, k))
    deviation = (z @ chol.T) * uncertainty.std
    centre = np.array([parameter_value(train, name) for name in uncertainty.names])
    values, clipped = _clip(train, uncertainty.names, centre + deviation)
    delays = rng.uniform(0.0, 2.0 * driver.reaction_delay_s, n)
    return Draws(train, uncertainty.names, values, delays, int(np.count_nonzero(clipped)), seed, driver)

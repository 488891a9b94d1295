"""The whole calibration of measured runs, as one named result, and its files.

    report = calibrate_runs(ident_runs, valid_runs, nominal)     # MeasuredRun lists
    write_outputs(report, out_dir)   # calibration.outputs: report.json, calibrated_train.yaml, residuals.csv,
                                     # PNG figures, report.md

Steps: the nominal model's error; sensitivity of the energy to the 11 parameters (±10 %); the 8
parameters identified on the identification runs (regularised toward the nominal); the effect
search on the calibrated model's residual (:mod:`train_advisory.calibration.effect_search`, with the
kinematic evidence of :mod:`train_advisory.calibration.evidence`); the noise floor from the data
(:mod:`train_advisory.calibration.noise_floor`), which decides "unexplained"; the error of the
three models (nominal, calibrated, calibrated with the selected effects) on identification,
validation and extrapolation runs. Validation and extrapolation runs are never used to fit;
extrapolation runs (unlike the identification runs: another driving style, the other direction)
help choose the effects (:mod:`train_advisory.calibration.extrapolation`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from train_advisory.calibration.effect_search import SearchResult, SearchSettings, judge, search
from train_advisory.calibration.effects import library
from train_advisory.calibration.extrapolation import Extrapolation, total_energy_error_pct
from train_advisory.calibration.identification import (
    CALIBRATED,
    CORRELATION_REPORTED,
    DESCRIPTIONS,
    CalibrationSettings,
    Identification,
    RunModel,
    SensitivityRow,
    errors_pct,
    identify,
    mean_error_pct,
    parameters_of,
    prepare,
    sensitivity,
)
from train_advisory.calibration.noise_floor import NoiseFloor, estimate_noise_floor
from train_advisory.io.measured_run import BagError, MeasuredRun
from train_advisory.model.train import Train
from train_advisory.units import J_PER_KWH

MODELS = ("nominal", "calibrated", "with_effects")
# residuals.csv, one row per run (see docs/usage.md)
SETS = ("identification", "validation", "extrapolation")
RESIDUALS_CSV_COLUMNS = ("run_id", "set", "measured_energy_kwh", *(f"{m}_energy_kwh" for m in MODELS),
                         *(f"{m}_error_pct" for m in MODELS))


@dataclass(frozen=True)
class CalibrationReport:
    identification: list[RunModel]
    validation: list[RunModel]
    nominal: Train
    sensitivity: list[SensitivityRow]
    calibrated: Identification
    search: SearchResult
    rejected: list[BagError] = field(default_factory=list)
    wall_s: float = 0.0
    inverse_fit: dict = field(default_factory=dict)   # run id -> how well the reconstructed command fits
    noise_floor: NoiseFloor | None = None   # None where a fixed threshold was configured
    extrapolation: list[RunModel] = field(default_factory=list)   # never fitted; judge the effects

    @property
    def with_effects(self) -> Train:
        return self.search.final.train

    def models(self) -> dict[str, Train]:
        return {"nominal": self.nominal, "calibrated": self.calibrated.train, "with_effects": self.with_effects}

    def sets(self) -> dict[str, list[RunModel]]:
        return {"identification": self.identification, "validation": self.validation,
                "extrapolation": self.extrapolation}

    def error_pct(self) -> dict[str, dict[str, float | None]]:
        out = {}
        for name, train in self.models().items():
            out[name] = {split: mean_error_pct(runs, train) if runs else None for split, runs in self.sets().items()}
        return out

    def per_run_error_pct(self) -> dict[str, dict[str, float]]:
        runs = self.identification + self.validation + self.extrapolation
        return {name: errors_pct(runs, train) for name, train in self.models().items()}

    def total_energy_error_pct(self) -> dict[str, dict[str, float]]:
        """Per model and run, the error on the run's total net energy, % (signed)."""
        runs = self.identification + self.validation + self.extrapolation
        return {name: {m.run_id: total_energy_error_pct(m, train) for m in runs}
                for name, train in self.models().items()}

    def residual_rows(self) -> list[tuple]:
        """The rows of ``residuals.csv`` (:data:`RESIDUALS_CSV_COLUMNS`): per run, its set
        (identification or validation), the cumulative net energy at its last sample point as
        measured (the meter as recorded) and as each model gives it on the measured trajectory,
        kWh (the values the error compares, ``RunModel.measured_at`` / ``simulated_at``), and
        each model's error on the run, % (``per_run_error_pct``: the relative L2 norm along the
        run, not the difference of the final energies)."""
        errors = self.per_run_error_pct()
        models = self.models()
        rows = []
        for split, runs in self.sets().items():
            for m in runs:
                energies = [float(m.simulated_at(models[name])[-1]) / J_PER_KWH for name in MODELS]
                rows.append((m.run_id, split, float(m.measured_at(0.0)[-1]) / J_PER_KWH, *energies,
                             *(errors[name][m.run_id] for name in MODELS)))
        return rows

    def to_dict(self) -> dict:
        s = self.search
        ids = [e.id for e in s.selected]

        def evidence(e):
            return {"error_reduction_pct": e.error_reduction_pct, "held_out_error_pct": e.cv_error_pct,
                    "held_out_error_without_pct": e.base_cv_error_pct, "improved_runs": e.improved_runs,
                    "delta_bic": e.delta_bic, "fit_error_pct": e.fit_error_pct, "at_bound": e.at_bound,
                    "parameter_std": e.parameter_std, "determined": e.determined,
                    "trades_with": [{"a": a, "b": b, "rho": rho} for a, b, rho in e.trades_with],
                    "selected_by": e.selected_by,
                    # which phases of which runs carry it: the energy fit reads every run whole
                    "energy_phases": [{"run": m.run_id, "phase": "whole run (cumulative net energy every 100 m)"}
                                      for m in self.identification] if e.identifiable else [],
                    "kinematics": e.kinematics.to_dict() if e.kinematics is not None else None,
                    "extrapolation": e.extrapolation.to_dict() if e.extrapolation is not None else None}

        last = {}
        for rnd in s.rounds:      # the latest round each candidate was judged in
            for e in rnd:
                last[e.id] = e
        candidates = [{"id": e.id, "error_reduction_pct": e.error_reduction_pct, "score": e.score,
                       "selected": e.id in ids, "identifiable": e.identifiable, "parameters": e.parameters,
                       "reason": e.reason, "evidence": evidence(e)} for e in last.values()]
        candidates.sort(key=lambda c: -c["score"])
        return {
            "runs": {"identification": [m.run_id for m in self.identification],
                     "validation": [m.run_id for m in self.validation],
                     "extrapolation": [m.run_id for m in self.extrapolation],
                     "rejected": [{"bag": e.source, "field": e.field, "problem": e.problem} for e in self.rejected]},
            "parameters": {"nominal": parameters_of(self.nominal), "identified": dict(self.calibrated.values),
                           "with_effects": dict(s.final.values),
                           "descriptions": {n: DESCRIPTIONS[n] for n in CALIBRATED},
                           # standard deviations from the Jacobian at the optimum, physical units
                           "std": {n: self.calibrated.std[n] for n in CALIBRATED},
                           "std_with_effects": s.final.std,
                           "correlations": {"threshold": CORRELATION_REPORTED,
                                            "identified": _pairs(self.calibrated),
                                            "with_effects": _pairs(s.final)},
                           "correlation_matrix": {"names": list(s.final.names),
                                                  "rho": s.final.correlation.tolist()
                                                  if s.final.correlation is not None else None},
                           "fit": {"identified": _fit_summary(self.calibrated),
                                   "with_effects": _fit_summary(s.final)}},
            "sensitivity": {r.parameter: r.magnitude_pct for r in self.sensitivity},
            "sensitivity_detail": {r.parameter: {"nominal": r.nominal, "minus_10_pct": r.minus_pct,
                                                 "plus_10_pct": r.plus_pct} for r in self.sensitivity},
            "error_pct": self.error_pct(),
            "per_run_error_pct": self.per_run_error_pct(),
            "total_energy_error_pct": self.total_energy_error_pct(),
            "effects": {
                "selected": [{"id": e.id, "parameters": e.parameters, "evidence": evidence(e)} for e in s.selected],
                "candidates": candidates,
                "rounds": [[{"id": e.id, "error_reduction_pct": e.error_reduction_pct, "selected": e.selected}
                            for e in rnd] for rnd in s.rounds],
                "unexplained": s.unexplained,
                "held_out_error_pct": {"calibrated": s.base_cv_error_pct, "with_effects": s.final_cv_error_pct},
                "extrapolation_error_pct": dict(s.extrapolation_error_pct) or None,
                "residual_structure_ratio": s.structure_ratio,
                "notes": list(s.notes),
                "explained_error_pct": s.explained_error_pct,
                "noise_floor": self.noise_floor.to_dict() if self.noise_floor is not None else
                {"rule": "a fixed threshold (effects.explained_error_pct)", "threshold_pct": s.explained_error_pct},
                # per round, under that round's model (the first: the calibrated 8 parameters)
                "kinematic_evidence": [k.to_dict() for k in s.kinematics],
            },
            "inverse_method": self.inverse_fit,
            "calibrate_wall_s": self.wall_s,
        }


def _pairs(ident: Identification) -> list[dict]:
    return [{"a": a, "b": b, "rho": rho} for a, b, rho in ident.strong_correlations(CORRELATION_REPORTED)]


# the fit's coordinates for the efficiency lines are their values at both ends of the power range
_COORDINATES = {"a_eta": "eta_T at full power", "b_eta": "eta_T at 0 W", "c_eta": "eta_R at full power",
                "d_eta": "eta_R at 0 W"}


def _fit_summary(ident: Identification) -> dict:
    f = ident.fit
    return {"method": "scipy.optimize.least_squares (trf)", "iterations": f.iterations,
            "evaluations": f.evaluations, "converged": f.converged,
            "at_bound": [_COORDINATES.get(n, n) for n, a in zip(ident.names, f.active) if a != 0]}


def calibrate_runs(identification: list[MeasuredRun], validation: list[MeasuredRun], nominal: Train,
                   calibration: CalibrationSettings | None = None, search_settings: SearchSettings | None = None,
                   rejected: list[BagError] | None = None, progress=None,
                   extrapolation: list[MeasuredRun] | None = None) -> CalibrationReport:
    """Calibrate ``nominal`` on ``identification`` runs; choose the effects on them and on
    ``extrapolation`` runs (never fitted); judge on ``validation`` runs."""
    t0 = time.perf_counter()
    if not identification:
        raise ValueError("calibration needs at least one identification run")
    step = progress or (lambda label: None)
    step("preparing runs")
    ident = prepare(identification)
    valid = prepare(validation)
    extra = prepare(list(extrapolation or []))
    step("sensitivity")
    sens = sensitivity(ident, nominal)
    step("identification")
    calibrated = identify(ident, nominal, calibration)
    search_settings = search_settings or SearchSettings()
    directions = {r.line.direction for r in identification}
    result = search(ident, nominal, calibrated, library(nominal, directions), calibration, search_settings,
                    progress=lambda cid: step(f"effect {cid}"),
                    extrapolation=Extrapolation(extra) if extra else None)
    floor = None
    if search_settings.explained_error_pct is None:
        step("noise floor")
        floor = estimate_noise_floor(ident, result.final, nominal, calibration, search_settings.noise_floor_factor)
        result = judge(result, floor.threshold_pct)
    step("inverse method check")
    fits = {m.run_id: inverse_fit(m, result.final.train) for m in ident + valid + extra}
    return CalibrationReport(ident, valid, nominal, sens, calibrated, result, list(rejected or []),
                             time.perf_counter() - t0, fits, floor, extra)


def inverse_fit(model: RunModel, train: Train) -> dict:
    """How well the command reconstructed for ``train`` reproduces the run when simulated (RK4)."""
    from train_advisory.calibration.inverse import check_forward, invert

    sim = model.sim.with_train(model.train_for(train))
    result = invert(model.run, sim, model.kin)
    traj = check_forward(result, sim)
    v_meas = np.interp(traj.t_s, model.kin.t_s, model.kin.speed_mps)
    s_meas = np.interp(traj.t_s, model.kin.t_s, model.kin.position_m)
    moving = result.kinematics.speed_mps > 0.05
    return {"speed_rms_mps": float(np.sqrt(np.mean((traj.speed_mps - v_meas) ** 2))),
            "position_max_error_m": float(np.max(np.abs(traj.position_m - s_meas))),
            # the share of the run where the measurement needs > 3 % more traction than the model has
            # (noise around full traction stays below that)
            "traction_shortfall_share": float(np.mean(result.shortfall_n[moving] > 0.03 * result.traction_n[moving]))
            if moving.any() else 0.0}


def calibrated_train(report: CalibrationReport) -> Train:
    """The train file's train with the identified values and the selected effects (declared mass
    of the nominal file kept: each run states its own)."""
    return report.with_effects.with_mass(report.nominal.mass_kg).replace(source="")


def load_settings(path: str | Path) -> tuple[CalibrationSettings, SearchSettings]:
    """Read ``config/calibration.yaml`` (format: ``config/README.md``); every key is optional (its
    default: ``CalibrationSettings`` / ``SearchSettings``), unknown keys are errors."""
    from train_advisory.io.checker import read_input

    data, check = read_input(Path(path), "yaml")
    top = check.section(data, "", {"identification", "effects"})
    ident = top.section("identification", {"prior", "regularisation", "bound_sd"}, required=False)
    default = CalibrationSettings()
    given = ident.section("prior", set(CALIBRATED), required=False)
    prior = {k: given.number(k, v, minimum=0.0, exclusive=True, maximum=10.0) for k, v in default.prior.items()}
    cal = CalibrationSettings(
        prior=prior,
        regularisation=ident.number("regularisation", default.regularisation, minimum=0.0),
        bound_sd=ident.number("bound_sd", default.bound_sd, minimum=0.0, exclusive=True))
    fx = top.section("effects", {"min_reduction_pct", "min_consistency", "max_effects", "explained_error_pct",
                                 "determined_sd", "noise_floor_factor", "kinematics"}, required=False)
    sd = SearchSettings()
    search_settings = SearchSettings(
        min_reduction_pct=fx.number("min_reduction_pct", sd.min_reduction_pct, minimum=0.0, maximum=100.0),
        min_consistency=fx.number("min_consistency", sd.min_consistency, minimum=0.0, maximum=1.0),
        max_effects=fx.integer("max_effects", sd.max_effects, minimum=0),
        explained_error_pct=fx.number("explained_error_pct", sd.explained_error_pct, minimum=0.0, exclusive=True),
        determined_sd=fx.number("determined_sd", sd.determined_sd, minimum=0.0),
        noise_floor_factor=fx.number("noise_floor_factor", sd.noise_floor_factor, minimum=0.0, exclusive=True),
        kinematics=fx.boolean("kinematics", sd.kinematics))
    return cal, search_settings


@dataclass(frozen=True)
class RunSelection:
    """The runs of one train, out of those read; the others are named in ``skipped``."""

    identification: list[MeasuredRun]
    validation: list[MeasuredRun]
    skipped: list[str]
    extrapolation: list[MeasuredRun] = field(default_factory=list)


def select_runs(identification: list[MeasuredRun], validation: list[MeasuredRun], train_id: str,
                extrapolation: list[MeasuredRun] = ()) -> RunSelection:
    """Keep the runs of train ``train_id``: one calibration calibrates one train."""
    skipped = [f"run {r.run_id}: train {r.train.train_id}, not {train_id}"
               for r in [*identification, *validation, *extrapolation] if r.train.train_id != train_id]
    return RunSelection([r for r in identification if r.train.train_id == train_id],
                        [r for r in validation if r.train.train_id == train_id], skipped,
                        [r for r in extrapolation if r.train.train_id == train_id])

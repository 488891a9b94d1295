"""Trace the calibrated model's residual to effects it lacks (beyond the paper).

For every candidate of :mod:`train_advisory.calibration.effects`, its parameters are fitted together with the
8 calibration parameters, and the candidate is judged on runs the fit did not see: leave-one-run-
out cross-validation over the identification runs. A candidate is selected when

- the mean held-out error drops by at least ``min_reduction_pct`` against the model without it,
- the held-out error drops on at least ``min_consistency`` of the runs (one lucky run is no
  evidence),
- its fitted parameters are not stuck at a bound of their plausible range, and
- they are determined: each lies at least ``determined_sd`` standard deviations (from the
  Jacobian at the optimum, with the base parameters it trades with free:
  :attr:`~train_advisory.calibration.identification.Identification.std`) from the value at which
  the term is absent (``EffectParameter.neutral``; for a cap that is infinite, from 0: the cap
  itself must be known to within half its value). A term whose size the data cannot tell from
  zero is not named, however much it lowers the error.

With extrapolation runs (:mod:`train_advisory.calibration.extrapolation`: runs unlike the
identification runs, by driving style and by direction, never fitted), every candidate is also
judged on how well the model predicts them: one that makes them worse is rejected, one that the
cross-validation misses but that predicts them much better is selected, and the passing candidate
with the lowest extrapolation error is taken. The final model's extrapolation error above
``explained_error_pct`` makes the residual unexplained too.

Selection is greedy: the best candidate is added, then the others are judged again on top of it,
until none passes (at most ``max_effects``). Held-out runs make a fit of the noise pay: an effect
that only fits noise predicts held-out runs worse. A Bayesian information criterion over the
whole fit (with one independent sample per ``bic_sample_m`` of line, the residuals being strongly
correlated along a run) is reported as a second opinion.

Beside the energy, the kinematics (:mod:`train_advisory.calibration.evidence`):
each round, the braking phases, the acceleration ceilings and the coasting phases of the runs are
read under the current model; a candidate they name (``mass_offset``, ``regen_limit``,
``adhesion_limit``) is fitted from their estimate (its bounds narrowed to a few of their standard
deviations) and passes when the held-out energy error does not get worse beyond
``kinematic_tolerance``, even if the energy alone could not tell it from the base parameters; its
determination is the kinematics'. An ``adhesion_limit`` changes no energy under the inverse method:
the kinematics alone name it.

The residual is *unexplained* when the held-out error of the final model (with whatever was
selected) stays above a threshold: then no candidate explains it, and the report says so instead
of naming the least bad candidate. The threshold is ``noise_floor_factor`` times the noise floor
estimated from the data (:mod:`train_advisory.calibration.noise_floor`: meter resolution,
run-to-run repeatability, the inverse method's reproduction error; :func:`judge`), unless
``explained_error_pct`` fixes it. The ratio of the smooth to the
rough part of the residual along the line is reported as a second, scale-free indicator.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from train_advisory.calibration.effects import NO_ENERGY_SIGNATURE, EffectCandidate, EffectParameter
from train_advisory.calibration.evidence import EvidenceResult, EvidenceSettings, KinematicEvidence, kinematic_evidence
from train_advisory.calibration.extrapolation import Extrapolation, ExtrapolationEvidence
from train_advisory.calibration.identification import (
    CalibrationSettings,
    Identification,
    RunModel,
    identify,
)
from train_advisory.model.train import Train


@dataclass(frozen=True)
class SearchSettings:
    min_reduction_pct: float = 25.0
    min_consistency: float = 0.75
    max_effects: int = 3
    bic_sample_m: float = 2000.0
    explained_error_pct: float | None = None   # a fixed threshold; None: from the data (noise_floor)
    noise_floor_factor: float = 3.0     # unexplained above this many times the noise floor
    smooth_window_m: float = 5000.0
    determined_sd: float = 2.0          # an effect's parameter this many std from its neutral value
    kinematics: bool = True             # use the kinematic evidence (calibration.evidence)
    kinematic_tolerance: float = 0.05   # a candidate the kinematics name may raise the held-out error this much
    kinematic_bound_sd: float = 3.0     # its fit stays within this many of their std of their estimate


@dataclass(frozen=True)
class CandidateEvidence:
    id: str
    parameters: dict[str, float]
    fit_error_pct: float             # mean error on the identification runs, fitted on all of them
    cv_error_pct: float              # mean held-out error
    base_cv_error_pct: float         # same, without the candidate
    error_reduction_pct: float       # 100 (1 - cv / base_cv)
    improved_runs: float             # share of held-out runs whose error dropped
    delta_bic: float                 # BIC(with) - BIC(without); < 0 favours the candidate
    at_bound: bool
    identifiable: bool
    selected: bool = False
    reason: str = ""
    parameter_std: dict[str, float] = field(default_factory=dict)   # of ``parameters``, same units
    determined: bool = True          # every parameter >= determined_sd std from its neutral value
    trades_with: list = field(default_factory=list)   # (its parameter, another, rho) with |rho| >= 0.8
    kinematics: KinematicEvidence | None = None        # the kinematic evidence of the round, if any
    selected_by: str = ""            # what made it pass: "energy" or "kinematics" ("": it did not)
    extrapolation: ExtrapolationEvidence | None = None   # on the extrapolation runs, when there are some

    @property
    def score(self) -> float:
        return self.error_reduction_pct


@dataclass(frozen=True)
class SearchResult:
    rounds: list[list[CandidateEvidence]]
    selected: list[CandidateEvidence]
    final: Identification            # the calibration with the selected effects
    base_cv_error_pct: float
    final_cv_error_pct: float
    structure_ratio: float           # of the final model's residual
    unexplained: bool
    notes: list[str] = field(default_factory=list)
    kinematics: list[EvidenceResult] = field(default_factory=list)   # per round, under that round's model
    explained_error_pct: float = 0.5   # the threshold used (from the noise floor when one is given)
    extrapolation_error_pct: dict[str, float] = field(default_factory=dict)   # calibrated, with_effects
    extrapolation_run_ids: tuple[str, ...] = ()


def held_out_errors(models: list[RunModel], nominal: Train, settings: CalibrationSettings,
                    effects: tuple[EffectCandidate, ...], start: Identification) -> np.ndarray:
    """Leave-one-run-out: each run's error under the model fitted on the other runs."""
    if len(models) < 3:
        return np.array([m.error(start.train) for m in models])
    out = []
    for i, m in enumerate(models):
        rest = models[:i] + models[i + 1:]
        fit = identify(rest, nominal, settings, effects, start=start, max_iter=15)
        out.append(m.error(fit.train))
    return np.array(out)


def _scanned_start(models: list[RunModel], current: Identification, cand: EffectCandidate,
                   points: int = 13) -> Identification:
    """Start the candidate's fit from the best of a coarse scan of its first parameter: some
    terms (a cap, a delay) have no gradient at a start where they do not bite."""
    first = cand.parameters[0]
    values = {p.name: p.start for p in cand.parameters}
    best, best_cost = dict(values), float("inf")
    for x in np.linspace(first.lower, first.upper, points).tolist() + [first.start]:
        trial = {**values, first.name: x}
        train = cand.apply(current.train, trial)
        cost = sum(float(np.sum(m.residual(train) ** 2)) for m in models)
        if cost < best_cost:
            best, best_cost = trial, cost
    return Identification(current.train, current.values, {**current.effect_values, cand.id: best}, current.fit)


def _determined(value: float, std: float, neutral: float, z: float) -> bool:
    """``value`` is at least ``z`` standard deviations from ``neutral`` (from 0 when the neutral
    value is infinite: a cap); an unknown (NaN) std determines nothing."""
    if not np.isfinite(std):
        return False
    distance = abs(value - neutral) if np.isfinite(neutral) else abs(value)
    return distance >= z * std


def _bic(models: list[RunModel], train: Train, k: int, sample_m: float) -> float:
    rss, n = 0.0, 0.0
    for m in models:
        r = m.residual(train)
        length = m.sample_position_m[-1] - m.sample_position_m[0]
        n_eff = max(length / sample_m, 1.0)
        rss += float(r @ r) * n_eff / len(r)
        n += n_eff
    return n * np.log(max(rss / n, 1e-300)) + k * np.log(n)


def residual_structure(models: list[RunModel], train: Train, window_m: float) -> float:
    """Ratio of the smooth part of the residual (moving mean over ``window_m``) to its rough part,
    pooled over runs: about 1 or less for noise, large for a systematic model error."""
    smooth2, rough2 = 0.0, 0.0
    for m in models:
        r = m.residual(train)
        w = max(int(window_m / (m.sample_position_m[1] - m.sample_position_m[0])), 1)
        if len(r) <= 2 * w:
            continue
        kernel = np.ones(w) / w
        sm = np.convolve(np.concatenate([np.full(w // 2, r[0]), r, np.full(w - 1 - w // 2, r[-1])]), kernel, "valid")
        rough = r - sm
        # the rough part of noise that was smoothed away is about rough / sqrt(w): compare like with like
        smooth2 += float(sm @ sm)
        rough2 += float(rough @ rough) / w
    return float(np.sqrt(smooth2 / rough2)) if rough2 > 0 else float("inf")


def _narrowed(cand: EffectCandidate, kin: KinematicEvidence, sd: float) -> EffectCandidate:
    """``cand`` started at the kinematic estimate, bounded to ``sd`` of its std (at least 1 % of it)."""
    def one(p: EffectParameter) -> EffectParameter:
        if p.name != kin.parameter or not np.isfinite(kin.value):
            return p
        half = sd * max(kin.std if np.isfinite(kin.std) else 0.0, 0.01 * abs(kin.value), 1e-9 * p.scale)
        lo, hi = max(p.lower, kin.value - half), min(p.upper, kin.value + half)
        if not lo < hi:      # the estimate outside the plausible range: the range as it is
            return dataclasses.replace(p, start=min(max(kin.value, p.lower), p.upper))
        start = min(max(kin.value, lo), hi)
        return dataclasses.replace(p, start=start, lower=lo, upper=hi, scale=max(min(p.scale, hi - lo), 1e-9))
    return dataclasses.replace(cand, parameters=tuple(one(p) for p in cand.parameters))


def _kinematic_only(cand: EffectCandidate, kin: KinematicEvidence, current: Identification, base_cv: np.ndarray,
                    improved: float = 0.0) -> tuple[Identification, CandidateEvidence]:
    """A candidate without an energy signature (adhesion) named by the kinematics: set, not fitted."""
    values = {kin.parameter: float(kin.value)}
    fit = Identification(cand.apply(current.train, values), current.values,
                         {**current.effect_values, cand.id: values}, current.fit, current.names, current.covariance)
    ev = CandidateEvidence(
        id=cand.id, parameters=values, fit_error_pct=float("nan"), cv_error_pct=float(base_cv.mean() * 100),
        base_cv_error_pct=float(base_cv.mean() * 100), error_reduction_pct=0.0, improved_runs=improved,
        delta_bic=0.0, at_bound=False, identifiable=False,
        reason=f"named by the kinematics ({kin.statistic}: {kin.statistic_value:.3g}); no energy signature",
        parameter_std={kin.parameter: kin.std}, determined=True, kinematics=kin, selected_by="kinematics")
    return fit, ev


def search(models: list[RunModel], nominal: Train, calibrated: Identification,
           candidates: tuple[EffectCandidate, ...], calibration: CalibrationSettings | None = None,
           settings: SearchSettings | None = None, progress=None,
           evidence_settings: EvidenceSettings | None = None,
           explained_error_pct: float | None = None, extrapolation: Extrapolation | None = None) -> SearchResult:
    """The greedy effect search; ``explained_error_pct`` (from the noise floor,
    :mod:`train_advisory.calibration.noise_floor`) replaces ``settings.explained_error_pct``;
    ``extrapolation``: runs never fitted, unlike the fitted ones, that judge the candidates too
    (:mod:`train_advisory.calibration.extrapolation`)."""
    calibration = calibration or CalibrationSettings()
    settings = settings or SearchSettings()
    threshold = (explained_error_pct if explained_error_pct is not None else
                 settings.explained_error_pct if settings.explained_error_pct is not None else 0.5)
    kinematics_rounds: list[EvidenceResult] = []
    chosen: list[EffectCandidate] = []
    current = calibrated
    base_cv = held_out_errors(models, nominal, calibration, (), current)
    first_base = float(base_cv.mean() * 100)
    rounds: list[list[CandidateEvidence]] = []
    selected: list[CandidateEvidence] = []
    remaining = list(candidates)
    notes: list[str] = []
    k_base = len(calibrated.values)
    while remaining and len(chosen) < settings.max_effects:
        bic_base = _bic(models, current.train, k_base + sum(len(c.parameters) for c in chosen), settings.bic_sample_m)
        evidence = []
        kin = kinematic_evidence(models, current.train, evidence_settings) if settings.kinematics else None
        if kin is not None:
            kinematics_rounds.append(kin)
        named = kin.named() if kin is not None else {}
        for cand in remaining:
            if progress:
                progress(cand.id)
            kin_ev = kin.evidence.get(cand.id) if kin is not None else None
            if not cand.identifiable and cand.id in named:
                fit, ev = _kinematic_only(cand, named[cand.id], current, base_cv)
                evidence.append((True, fit, base_cv, ev))
                continue
            if not cand.identifiable:   # no energy signature: nothing to fit, nothing to select
                evidence.append((False, None, None, CandidateEvidence(
                    id=cand.id, parameters=cand.start_values(nominal), fit_error_pct=float("nan"),
                    cv_error_pct=float(base_cv.mean() * 100), base_cv_error_pct=float(base_cv.mean() * 100),
                    error_reduction_pct=0.0, improved_runs=0.0, delta_bic=0.0, at_bound=False, identifiable=False,
                    reason=(cand.why_not_identifiable or NO_ENERGY_SIGNATURE)
                    + (f"; kinematics: {kin_ev.reason}" if kin_ev is not None else ""), kinematics=kin_ev)))
                continue
            by_kinematics = cand.id in named
            fitted = _narrowed(cand, named[cand.id], settings.kinematic_bound_sd) if by_kinematics else cand
            effects = tuple(chosen) + (fitted,)
            start = (Identification(current.train, current.values, {**current.effect_values,
                                                                    cand.id: fitted.start_values(nominal)},
                                    current.fit) if by_kinematics else _scanned_start(models, current, fitted))
            fit = identify(models, nominal, calibration, effects, start=start)
            cv = held_out_errors(models, nominal, calibration, effects, fit)
            reduction = 100.0 * (1.0 - cv.mean() / base_cv.mean())
            improved = float(np.mean(cv < base_cv))
            values = fit.effect_values[cand.id]
            at_bound = any(abs(values[p.name] - b) <= 1e-3 * p.scale for p in cand.parameters
                           for b in (p.lower, p.upper)) and reduction > 0
            std = fit.std
            p_std = {p.name: float(std.get(p.name, np.nan)) for p in cand.parameters}
            own = {p.name for p in cand.parameters}
            trades = [t for t in fit.strong_correlations() if t[0] in own or t[1] in own]
            undetermined = [p for p in cand.parameters if not _determined(values[p.name], p_std[p.name], p.neutral,
                                                                          settings.determined_sd)]
            bic = _bic(models, fit.train, k_base + sum(len(c.parameters) for c in effects), settings.bic_sample_m)
            fit_err = float(np.mean([m.error(fit.train) for m in models]) * 100)
            ok = (cand.identifiable and reduction >= settings.min_reduction_pct
                  and improved >= settings.min_consistency and not at_bound and not undetermined)
            by = "energy" if ok else ""
            if by_kinematics:
                k_ev = named[cand.id]
                p_std = {**p_std, k_ev.parameter: k_ev.std}   # determined by the kinematics
                undetermined = []
                at_bound = False
                kin_ok = reduction >= -100.0 * settings.kinematic_tolerance
                if kin_ok and not ok:
                    ok, by = True, "kinematics"
            if by == "kinematics":
                reason = (f"named by the kinematics ({k_ev.statistic_value:.3g}: {k_ev.reason}); held-out energy "
                          f"error drops {reduction:.1f} %")
            elif not cand.identifiable:
                reason = cand.why_not_identifiable or NO_ENERGY_SIGNATURE
            elif reduction < settings.min_reduction_pct:
                reason = f"held-out error drops {reduction:.1f} % < {settings.min_reduction_pct:g} %"
            elif improved < settings.min_consistency:
                reason = f"improves only {improved:.0%} of held-out runs"
            elif at_bound:
                reason = "fitted parameter at the bound of its plausible range"
            elif undetermined:
                p = undetermined[0]
                reason = (f"{p.name} = {values[p.name]:.4g} not determined: std {p_std[p.name]:.3g}, "
                          f"less than {settings.determined_sd:g} std from its neutral value")
            else:
                reason = "passes"
            ext = extrapolation.evidence(fit.train, current.train) if extrapolation else None
            if ext is not None:
                was_ok = ok
                ok, reason = extrapolation.verdict(ok, reason, ext, cand.identifiable and not at_bound
                                                   and not undetermined, threshold)
                by = by if ok == was_ok else ("extrapolation" if ok else "")
            evidence.append((ok, fit, cv, CandidateEvidence(
                id=cand.id, parameters=values, fit_error_pct=fit_err, cv_error_pct=float(cv.mean() * 100),
                base_cv_error_pct=float(base_cv.mean() * 100), error_reduction_pct=float(reduction),
                improved_runs=improved, delta_bic=float(bic - bic_base), at_bound=bool(at_bound),
                identifiable=cand.identifiable, reason=reason, parameter_std=p_std,
                determined=not undetermined, trades_with=trades, kinematics=kin_ev, selected_by=by,
                extrapolation=ext)))
        passing = [e for e in evidence if e[0]]
        if extrapolation:   # the model that predicts the runs unlike the fitted ones best
            best = min(passing, key=lambda e: e[3].extrapolation.error_pct) if passing else None
        else:
            best = max(passing, key=lambda e: e[3].error_reduction_pct) if passing else None
        round_ev = []
        for *_, ev in evidence:
            if best is not None and ev.id == best[3].id:
                ev = dataclasses.replace(ev, selected=True)
            round_ev.append(ev)
        rounds.append(round_ev)
        if best is None:
            break
        _, fit, cv, ev = best
        selected.append(next(e for e in round_ev if e.selected))
        cand = next(c for c in remaining if c.id == ev.id)
        if ev.kinematics is not None and ev.kinematics.named:   # later fits keep it near the kinematics' value
            cand = _narrowed(cand, ev.kinematics, settings.kinematic_bound_sd)
        chosen.append(cand)
        remaining = [c for c in remaining if c.id != ev.id]
        current, base_cv = fit, cv
    structure = residual_structure(models, current.train, settings.smooth_window_m)
    final_cv = float(base_cv.mean() * 100)
    extrapolation_error = {}
    if extrapolation:
        extrapolation_error = {"calibrated": float(extrapolation.errors(calibrated.train).mean() * 100),
                               "with_effects": float(extrapolation.errors(current.train).mean() * 100)}
    result = SearchResult(rounds=rounds, selected=selected, final=current, base_cv_error_pct=first_base,
                          final_cv_error_pct=final_cv, structure_ratio=structure, unexplained=False, notes=notes,
                          kinematics=kinematics_rounds, explained_error_pct=threshold,
                          extrapolation_error_pct=extrapolation_error,
                          extrapolation_run_ids=tuple(extrapolation.run_ids) if extrapolation else ())
    return judge(result, threshold)


EXTRAPOLATION_MIN_PCT = 0.5   # the least error threshold of the extrapolation runs


def judge(result: SearchResult, threshold_pct: float) -> SearchResult:
    """``result`` with "unexplained" decided against ``threshold_pct`` (the noise floor's)."""
    final_cv = result.final_cv_error_pct
    unexplained = final_cv > threshold_pct
    notes = [n for n in result.notes if not n.startswith("held-out error ")]
    if unexplained and not result.selected:
        notes.append(f"held-out error {final_cv:.2f} % > {threshold_pct:.3g} % and no candidate "
                     f"explains it: an effect outside the library")
    elif unexplained:
        notes.append(f"held-out error {final_cv:.2f} % > {threshold_pct:.3g} % remains after the "
                     f"selected effects")
    # the runs unlike the fitted ones (other driving, the other direction) are held to the noise
    # floor's threshold or EXTRAPOLATION_MIN_PCT, whichever is larger: the floor is measured on
    # runs like the fitted ones
    extrapolation_threshold = max(threshold_pct, EXTRAPOLATION_MIN_PCT)
    if result.extrapolation_error_pct.get("with_effects", 0.0) > extrapolation_threshold:
        unexplained = True
        notes = [n for n in notes if not n.startswith("the extrapolation runs ")]
        notes.append(f"the extrapolation runs ({', '.join(result.extrapolation_run_ids)}) are predicted "
                     f"{result.extrapolation_error_pct['with_effects']:.2f} % off > {extrapolation_threshold:.3g} %: "
                     f"the model does not extrapolate to other driving or the other direction")
    return dataclasses.replace(result, unexplained=bool(unexplained), notes=notes,
                               explained_error_pct=float(threshold_pct))

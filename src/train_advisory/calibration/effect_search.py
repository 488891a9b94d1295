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

The residual is *unexplained* when the held-out error of the final model (with whatever was
selected) stays above ``explained_error_pct``: then no candidate explains it, and the report says
so instead of naming the least bad candidate. The default, 0.5 %, is a few times what the inverse
method reaches on synthetic runs whose truth is in the model (0.1-0.2 %: smoothing, quantisation,
the brake-blending kink); real data with a 3 % calibrated error (the paper's) would be flagged,
rightly: something is then missing that the library does not hold. The ratio of the smooth to the
rough part of the residual along the line is reported as a second, scale-free indicator.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from train_advisory.calibration.effects import NO_ENERGY_SIGNATURE, EffectCandidate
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
    explained_error_pct: float = 0.5    # held-out error above which the residual is unexplained
    smooth_window_m: float = 5000.0
    determined_sd: float = 2.0          # an effect's parameter this many std from its neutral value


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
    extrapolation_error_pct: dict[str, float] = field(default_factory=dict)   # calibrated, with_effects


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


def search(models: list[RunModel], nominal: Train, calibrated: Identification,
           candidates: tuple[EffectCandidate, ...], calibration: CalibrationSettings | None = None,
           settings: SearchSettings | None = None, progress=None,
           extrapolation: Extrapolation | None = None) -> SearchResult:
    calibration = calibration or CalibrationSettings()
    settings = settings or SearchSettings()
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
        for cand in remaining:
            if progress:
                progress(cand.id)
            if not cand.identifiable:   # no energy signature: nothing to fit, nothing to select
                evidence.append((False, None, None, CandidateEvidence(
                    id=cand.id, parameters=cand.start_values(nominal), fit_error_pct=float("nan"),
                    cv_error_pct=float(base_cv.mean() * 100), base_cv_error_pct=float(base_cv.mean() * 100),
                    error_reduction_pct=0.0, improved_runs=0.0, delta_bic=0.0, at_bound=False, identifiable=False,
                    reason=cand.why_not_identifiable or NO_ENERGY_SIGNATURE)))
                continue
            effects = tuple(chosen) + (cand,)
            fit = identify(models, nominal, calibration, effects, start=_scanned_start(models, current, cand))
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
            if not cand.identifiable:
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
                ok, reason = extrapolation.verdict(ok, reason, ext, cand.identifiable and not at_bound
                                                   and not undetermined, settings.explained_error_pct)
            evidence.append((ok, fit, cv, CandidateEvidence(
                id=cand.id, parameters=values, fit_error_pct=fit_err, cv_error_pct=float(cv.mean() * 100),
                base_cv_error_pct=float(base_cv.mean() * 100), error_reduction_pct=float(reduction),
                improved_runs=improved, delta_bic=float(bic - bic_base), at_bound=bool(at_bound),
                identifiable=cand.identifiable, reason=reason, parameter_std=p_std,
                determined=not undetermined, trades_with=trades, extrapolation=ext)))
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
        chosen.append(next(c for c in remaining if c.id == ev.id))
        remaining = [c for c in remaining if c.id != ev.id]
        current, base_cv = fit, cv
    structure = residual_structure(models, current.train, settings.smooth_window_m)
    final_cv = float(base_cv.mean() * 100)
    unexplained = final_cv > settings.explained_error_pct
    if unexplained and not selected:
        notes.append(f"held-out error {final_cv:.2f} % > {settings.explained_error_pct:g} % and no candidate "
                     f"explains it: an effect outside the library")
    elif unexplained:
        notes.append(f"held-out error {final_cv:.2f} % > {settings.explained_error_pct:g} % remains after the "
                     f"selected effects")
    extrapolation_error = {}
    if extrapolation:
        extrapolation_error = {"calibrated": float(extrapolation.errors(calibrated.train).mean() * 100),
                               "with_effects": float(extrapolation.errors(current.train).mean() * 100)}
        if extrapolation_error["with_effects"] > settings.explained_error_pct:
            unexplained = True
            notes.append(f"the extrapolation runs ({', '.join(extrapolation.run_ids)}) are predicted "
                         f"{extrapolation_error['with_effects']:.2f} % off > {settings.explained_error_pct:g} %: "
                         f"the model does not extrapolate to other driving or the other direction")
    return SearchResult(rounds=rounds, selected=selected, final=current, base_cv_error_pct=first_base,
                        final_cv_error_pct=final_cv, structure_ratio=structure,
                        unexplained=bool(unexplained), notes=notes, extrapolation_error_pct=extrapolation_error)

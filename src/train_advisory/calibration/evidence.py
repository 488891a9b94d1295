"""Evidence from kinematics and the meter's power, phase by phase.

The energy fit compares cumulative energies; some effects are absorbed there by the 8 base
parameters on runs of one style. Beside it, this module looks at *phases* where the forces are
known, and asks each of three effects a direct question:

- **Mass** (``mass_offset``). Kinematics and meter alone have an exact symmetry: scaling the mass,
  the resistance, the traction force and ``eta_T`` by the same factor (and ``eta_R`` by its
  inverse) changes neither the measured motion nor the measured power. Gravity scales with the
  mass, so it does not break it either; only the train's *known capacities* do. While braking,
  the electric brake is saturated (demand above ``F_Be,max(v)``, the rest pneumatic) or alone
  (demand below it): saturated phases fix ``eta_R`` absolutely (the brake's capacity is known),
  and electric-only phases then give ``m k |a|`` against what was regenerated: the mass. The
  statistic is a least-squares fit, on 10 s blocks of braking, of the meter's net power
  (``EnergyMeter`` differentiated) against the power the calibrated model expects on the same
  measured kinematics, with three parameters: a scale of the recovery line, the mass offset and a
  regeneration cap.
- **Regeneration cap** (``regen_limit``): the same fit: where the model expects more regenerated
  power than the meter shows, at a *plateau* (a cap clips the high-power blocks, a lower
  efficiency scales them all), the cap is the plateau.
- **Adhesion** (``adhesion_limit``): acceleration ceilings. At full traction the force is known:
  ``F_T,max(v)``. Per run, the ceiling of the traction force the kinematics need (the mass as
  estimated), relative to the capacity, below and above the speed where the motors pass from
  their force limit to their power limit. A run driven at full power (ceiling near 1 above that
  speed) whose ceiling below it stays lower has met a force cap (a wet rail): its ceiling force
  is the adhesion limit. A driver who never uses full traction carries no evidence.
- **Resistance from coasting** (reported, not selected): where the model says the train coasts,
  ``m k a + m g sin`` against ``-R``: the scale of the calibrated resistance that coasting
  supports.

Each :class:`KinematicEvidence` says which phases of which runs carried it (:class:`PhaseUse`)
and its statistic; :func:`kinematic_evidence` computes them for the calibrated model, and the
effect search (:mod:`train_advisory.calibration.effect_search`) names an effect the kinematics
name even when the energy fit cannot tell it from the base parameters.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from train_advisory.calibration.fitting import least_squares, standard_deviations
from train_advisory.calibration.identification import RunModel, with_parameters
from train_advisory.calibration.inverse import InverseResult, invert
from train_advisory.model.train import Train

BLOCK_S = 10.0          # the meter's power is compared over blocks this long
GUARD_S = 5.0           # a braking block lies this far inside a braking phase (meter lag, smoothing)
MIN_SPEED_MPS = 3.0     # below this the brake blends out: no block


@dataclass(frozen=True)
class EvidenceSettings:
    z_min: float = 4.0                   # an estimate this many std from its neutral value
    mass_min_fraction: float = 0.03      # and a mass offset at least this share of the declared mass
    cap_max_fraction: float = 0.97       # a cap at most this share of the highest regenerated power expected
    cap_min_share: float = 0.05          # biting on at least this share of the braking blocks
    cap_min_reduction: float = 0.3       # lowering the braking fit's residual sum of squares this much
    adhesion_full_power: float = 0.95    # a run whose ceiling above the corner speed reaches this: full traction
    adhesion_max_ratio: float = 0.85     # its ceiling below the corner at most this share of it (clean: 0.92-0.95)
    min_blocks: int = 20                 # braking blocks needed for the braking fit


@dataclass(frozen=True)
class PhaseUse:
    """The phases of one run that carried a piece of evidence."""

    run_id: str
    phase: str
    duration_s: float


@dataclass(frozen=True)
class KinematicEvidence:
    effect: str                   # the effect id (EffectCandidate.id), or "resistance_from_coasting"
    parameter: str                # its ModelEffects field (or the reported quantity)
    value: float                  # the estimate, SI (inf: a cap that does not bite)
    std: float
    neutral: float                # the value at which the term is absent
    statistic: str                # what was computed
    statistic_value: float
    named: bool
    reason: str
    phases: tuple[PhaseUse, ...] = ()

    def to_dict(self) -> dict:
        return {"effect": self.effect, "parameter": self.parameter, "value": self.value, "std": self.std,
                "neutral": self.neutral, "statistic": self.statistic, "statistic_value": self.statistic_value,
                "named": self.named, "reason": self.reason,
                "phases": [{"run": p.run_id, "phase": p.phase, "duration_s": p.duration_s} for p in self.phases]}


@dataclass(frozen=True)
class BrakingFit:
    recovery_scale: float
    mass_offset_kg: float
    regen_cap_w: float
    std: dict[str, float]
    rss: float
    rss_without_cap: float
    rss_without_mass: float
    blocks: int
    cap_share: float              # share of braking blocks where the model expects more than the cap
    expected_max_w: float         # the highest regenerated power the model expects in a block


@dataclass(frozen=True)
class EvidenceResult:
    evidence: dict[str, KinematicEvidence]
    braking: BrakingFit | None = None
    notes: list[str] = field(default_factory=list)

    def named(self) -> dict[str, KinematicEvidence]:
        return {k: e for k, e in self.evidence.items() if e.named}

    def to_dict(self) -> dict:
        return {"method": "phases where the forces are known: braking blocks of "
                          f"{BLOCK_S:g} s (meter power against the model's), acceleration ceilings, coasting",
                "evidence": {k: e.to_dict() for k, e in self.evidence.items()},
                "notes": list(self.notes)}


# -- the blocks ------------------------------------------------------------------------------------
@dataclass
class _RunBlocks:
    model: RunModel
    edges_t_s: np.ndarray          # (n, 2) start and end of each braking block
    measured_w: np.ndarray         # the meter's mean net power over each (+ drawn)
    kind: np.ndarray               # 0 electric brake alone, 1 saturated, 2 mixed


def _phase_masks(res: InverseResult, train: Train) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per grid instant: braking, electric-only braking, saturated braking (the model's reading)."""
    v = res.kinematics.speed_mps
    eb, pb, tr = res.electric_brake_n, res.pneumatic_brake_n, res.traction_n
    braking = (eb + pb > 0.0) & (tr <= 0.0) & (v > MIN_SPEED_MPS)
    cap = np.minimum(train.electric_brake.max_force_n,
                     train.electric_brake.max_power_w / np.maximum(v, 1e-6))
    saturated = braking & (pb > 0.03 * cap)
    alone = braking & (pb <= 0.0) & (eb < 0.97 * cap)
    return braking, alone, saturated


def _blocks(model: RunModel, train: Train) -> _RunBlocks:
    sim = model.sim.with_train(model.train_for(train))
    res = invert(model.run, sim, model.kin)
    braking, alone, saturated = _phase_masks(res, train)
    t = res.kinematics.t_s
    dt = res.kinematics.dt_s
    guard = int(round(GUARD_S / dt))
    n_block = int(round(BLOCK_S / dt))
    starts, kinds = [], []
    i = 0
    n = len(t)
    while i + n_block < n:
        lo, hi = i - guard, i + n_block + guard
        if lo >= 0 and hi < n and braking[lo:hi + 1].all():
            seg = slice(i, i + n_block + 1)
            kinds.append(0 if alone[seg].all() else 1 if saturated[seg].all() else 2)
            starts.append(i)
            i += n_block
        else:
            i += 1
    edges = np.array([[t[s], t[s + n_block]] for s in starts]).reshape(-1, 2)
    delay = train.effects.meter_delay_s
    net = model.run.net_j
    e0 = np.interp(edges[:, 0] + delay, model.run.meter_t_s, net)
    e1 = np.interp(edges[:, 1] + delay, model.run.meter_t_s, net)
    return _RunBlocks(model, edges, (e1 - e0) / BLOCK_S, np.array(kinds, dtype=int))


def _expected_w(rb: _RunBlocks, train: Train) -> np.ndarray:
    sim = rb.model.sim.with_train(rb.model.train_for(train))
    res = invert(rb.model.run, sim, rb.model.kin)
    t = res.kinematics.t_s
    e0 = np.interp(rb.edges_t_s[:, 0], t, res.net_j)
    e1 = np.interp(rb.edges_t_s[:, 1], t, res.net_j)
    return (e1 - e0) / BLOCK_S


def _braking_train(train: Train, scale: float, mass_offset_kg: float, cap_w: float, mass_ref_kg: float) -> Train:
    """``train`` with its recovery line scaled, a mass offset and a cap. The Davis resistance
    follows the mass (``R`` scaled by ``(m + offset) / m``): the energy fit and the coasting phases
    fix ``R / m``, not ``R`` (the symmetry in the module's docstring), so a heavier train is one
    whose resistance is heavier in proportion."""
    er, d = train.recovery_efficiency, train.davis
    k = 1.0 + mass_offset_kg / mass_ref_kg
    out = with_parameters(train, {"c_eta": er.slope_per_w * scale, "d_eta": er.intercept * scale, "a_n": d.a_n * k,
                                  "b_n_per_mps": d.b_n_per_mps * k, "c_n_per_mps2": d.c_n_per_mps2 * k})
    fx = train.effects
    return out.with_effects(mass_offset_kg=fx.mass_offset_kg + mass_offset_kg, regen_max_power_w=cap_w,
                            tunnel_extra_c_n_per_mps2=fx.tunnel_extra_c_n_per_mps2 * k)


def braking_fit(runs: list[_RunBlocks], train: Train) -> BrakingFit | None:
    """Fit (recovery scale, mass offset, regeneration cap) on the braking blocks of ``runs``."""
    blocks = sum(len(rb.measured_w) for rb in runs)
    if blocks == 0:
        return None
    meas = np.concatenate([rb.measured_w for rb in runs])
    m_ref = float(np.mean([rb.model.run.train.mass_kg for rb in runs]))
    p_ref = 1e6
    uncapped = train.with_effects(regen_max_power_w=math.inf)
    base = np.concatenate([_expected_w(rb, uncapped) for rb in runs])
    expected_max = float(max(-base.min(), 1.0))

    def model_w(z):
        tr = _braking_train(uncapped, z[0], z[1] * 0.01 * m_ref, z[2] * p_ref if z[2] * p_ref < expected_max
                            else math.inf, m_ref)
        return np.concatenate([_expected_w(rb, tr) for rb in runs])

    def fit(free: tuple[bool, bool, bool], z_start):
        z_start = np.asarray(z_start, float)
        lo = np.array([0.5, -25.0, 0.05 * expected_max / p_ref])
        hi = np.array([1.5, 25.0, 1.05 * expected_max / p_ref])
        idx = [i for i, f in enumerate(free) if f]

        def res(x):
            z = z_start.copy()
            z[idx] = x
            return (model_w(z) - meas) / p_ref

        r = least_squares(res, z_start[idx], lo[idx], hi[idx], max_iter=30)
        z = z_start.copy()
        z[idx] = r.x
        return z, r

    no_cap = 1.05 * expected_max / p_ref
    z_nocap, r_nocap = fit((True, True, False), [1.0, 0.0, no_cap])
    # the cap: start from the best of a scan around the no-cap fit (no gradient where it does not bite)
    best, best_cost = z_nocap, r_nocap.cost
    for frac in np.linspace(0.3, 0.95, 14):
        z0 = np.array([z_nocap[0], z_nocap[1], frac * expected_max / p_ref])
        for scale in (z_nocap[0], 1.0 / frac ** 0.5):
            z0[0] = scale
            r = (model_w(z0) - meas) / p_ref
            cost = float(r @ r)
            if cost < best_cost:
                best, best_cost = z0.copy(), cost
    z_full, r_full = fit((True, True, True), best)
    if r_full.cost > r_nocap.cost:      # the cap does not help: the no-cap fit, the cap out of reach
        z_full, r_full = fit((True, True, True), z_nocap)
    z_nomass, r_nomass = fit((True, False, True), [z_full[0], 0.0, z_full[2]])
    n_eff = max(blocks - 3, 1)
    s2 = r_full.cost / n_eff
    cov = r_full.covariance(s2)
    sd = standard_deviations(cov)
    cap_w = z_full[2] * p_ref
    biting = cap_w < expected_max
    cap_share = float(np.mean(-base > 1.02 * cap_w)) if biting else 0.0
    return BrakingFit(recovery_scale=float(z_full[0]), mass_offset_kg=float(z_full[1] * 0.01 * m_ref),
                      regen_cap_w=float(cap_w) if biting else math.inf,
                      std={"recovery_scale": float(sd[0]), "mass_offset_kg": float(sd[1] * 0.01 * m_ref),
                           "regen_cap_w": float(sd[2] * p_ref) if biting and sd[2] > 0 else math.inf},
                      rss=r_full.cost, rss_without_cap=r_nocap.cost, rss_without_mass=r_nomass.cost,
                      blocks=blocks, cap_share=cap_share, expected_max_w=expected_max)


# -- acceleration ceilings -------------------------------------------------------------------------
@dataclass(frozen=True)
class Ceiling:
    run_id: str
    below_corner: float      # ceiling of the needed traction over the capacity, force-limited speeds
    above_corner: float      # the same, power-limited speeds
    force_n: float           # the ceiling force below the corner
    below_s: float
    above_s: float


def acceleration_ceiling(model: RunModel, train: Train, quantile: float = 0.98) -> Ceiling | None:
    sim = model.sim.with_train(model.train_for(train))
    res = invert(model.run, sim, model.kin)
    v = res.kinematics.speed_mps
    need = res.traction_n
    cap = np.minimum(train.traction.max_force_n, train.traction.max_power_w / np.maximum(v, 1e-6))
    corner = train.traction.max_power_w / train.traction.max_force_n
    pulling = need > 0.02 * cap
    below = pulling & (v > MIN_SPEED_MPS) & (v < 0.9 * corner)
    above = pulling & (v > 1.1 * corner)
    if below.sum() < 10 or above.sum() < 10:
        return None
    ratio = need / cap
    dt = res.kinematics.dt_s
    return Ceiling(model.run_id, float(np.quantile(ratio[below], quantile)),
                   float(np.quantile(ratio[above], quantile)),
                   float(np.quantile(need[below], quantile)), float(below.sum() * dt), float(above.sum() * dt))


# -- coasting --------------------------------------------------------------------------------------
def coasting_resistance(models: list[RunModel], train: Train) -> tuple[float, float, list[PhaseUse]]:
    """The scale of the model's resistance that the coasting phases support: ``m k a - W = -s R``
    where the model neither pulls nor brakes (least squares over the grid instants), its std."""
    from train_advisory.sim.kernel import resistance_at

    num, den, res2, n, uses = 0.0, 0.0, 0.0, 0, []
    pairs = []
    for m in models:
        run_train = m.train_for(train)
        sim = m.sim.with_train(run_train)
        res = invert(m.run, sim, m.kin)
        v = res.kinematics.speed_mps
        cap = np.minimum(train.traction.max_force_n, train.traction.max_power_w / np.maximum(v, 1e-6))
        coast = (np.abs(res.traction_n) + res.electric_brake_n + res.pneumatic_brake_n < 0.01 * cap) & (v > 10.0)
        if coast.sum() < 20:
            continue
        p = sim.params
        idx = np.flatnonzero(coast)
        r = np.empty(len(idx))
        w = np.empty(len(idx))
        for j, i in enumerate(idx):
            r[j], w[j] = resistance_at(p, sim.effects, sim.profile.cells, res.kinematics.position_m[i], v[i])
        lhs = p.mass_kg * p.rotating_mass_factor * res.kinematics.accel_mps2[idx] - w   # = -R measured
        pairs.append((lhs, r))
        uses.append(PhaseUse(m.run_id, "coasting", float(len(idx) * res.kinematics.dt_s)))
    for lhs, r in pairs:
        num += float(-lhs @ r)
        den += float(r @ r)
    if den <= 0:
        return math.nan, math.nan, uses
    scale = num / den
    for lhs, r in pairs:
        e = -lhs - scale * r
        res2 += float(e @ e)
        n += len(r)
    # one independent sample per smoothing width (3 grid steps)
    std = math.sqrt(res2 / max(n - 1, 1) / den * 3.0)
    return scale, std, uses


# -- all of it -------------------------------------------------------------------------------------
def kinematic_evidence(models: list[RunModel], train: Train,
                       settings: EvidenceSettings | None = None) -> EvidenceResult:
    """The kinematic evidence for ``mass_offset``, ``regen_limit`` and ``adhesion_limit`` on the
    runs ``models`` under the calibrated ``train``, and the coasting resistance."""
    settings = settings or EvidenceSettings()
    notes: list[str] = []
    runs = [_blocks(m, train) for m in models]
    fit = braking_fit(runs, train) if sum(len(r.measured_w) for r in runs) >= settings.min_blocks else None
    evidence: dict[str, KinematicEvidence] = {}
    m_ref = float(np.mean([m.run.train.mass_kg for m in models]))
    kinds = ("electric brake alone", "electric brake saturated", "blending")

    def uses(select) -> tuple[PhaseUse, ...]:
        out = []
        for rb in runs:
            for k, name in enumerate(kinds):
                n = int(np.sum(select(rb) & (rb.kind == k)))
                if n:
                    out.append(PhaseUse(rb.model.run_id, f"braking, {name}", n * BLOCK_S))
        return tuple(out)

    if fit is None:
        notes.append(f"fewer than {settings.min_blocks} braking blocks of {BLOCK_S:g} s: no braking evidence")
    else:
        sd = fit.std["mass_offset_kg"]
        z = abs(fit.mass_offset_kg) / sd if sd > 0 else math.inf
        alone = sum(int(np.sum(rb.kind == 0)) for rb in runs)
        reduction = 1.0 - fit.rss / fit.rss_without_mass if fit.rss_without_mass > 0 else 0.0
        big = abs(fit.mass_offset_kg) >= settings.mass_min_fraction * m_ref
        named = bool(z >= settings.z_min and big and alone > 0)
        reason = ("passes" if named else
                  "no electric-only braking block: the mass is not separated from the recovery efficiency"
                  if alone == 0 else
                  f"{fit.mass_offset_kg / m_ref:+.1%} of the declared mass, under "
                  f"{settings.mass_min_fraction:.1%}" if not big else
                  f"{z:.1f} std from 0, under {settings.z_min:g}")
        evidence["mass_offset"] = KinematicEvidence(
            "mass_offset", "mass_offset_kg", fit.mass_offset_kg + train.effects.mass_offset_kg, sd, 0.0,
            "braking blocks: meter net power against the model's, fitted with a recovery scale "
            f"({fit.recovery_scale:.3f}), a mass offset and a regeneration cap; z = |offset| / std "
            f"(residual sum of squares {100 * reduction:.0f} % lower than with the declared mass)",
            float(z), named, reason, uses(lambda rb: np.ones(len(rb.kind), bool)))
        cap, cap_sd = fit.regen_cap_w, fit.std["regen_cap_w"]
        red = 1.0 - fit.rss / fit.rss_without_cap if fit.rss_without_cap > 0 else 0.0
        if math.isfinite(cap):
            z_cap = cap / cap_sd if cap_sd > 0 else math.inf
            named = bool(cap <= settings.cap_max_fraction * fit.expected_max_w and fit.cap_share
                         >= settings.cap_min_share and red >= settings.cap_min_reduction and z_cap >= settings.z_min)
            reason = ("passes" if named else
                      f"the cap is {cap / fit.expected_max_w:.0%} of the highest regenerated power expected"
                      if cap > settings.cap_max_fraction * fit.expected_max_w else
                      f"bites on {fit.cap_share:.0%} of the braking blocks, under {settings.cap_min_share:.0%}"
                      if fit.cap_share < settings.cap_min_share else
                      f"lowers the residual by {red:.0%}, under {settings.cap_min_reduction:.0%}"
                      if red < settings.cap_min_reduction else f"{z_cap:.1f} std from 0")
        else:
            z_cap, named, reason = 0.0, False, "no plateau: the fitted cap does not bite"

        def biting(rb, cap=cap):
            if not math.isfinite(cap):
                return np.zeros(len(rb.kind), bool)
            return -_expected_w(rb, train.with_effects(regen_max_power_w=math.inf)) > 1.02 * cap

        evidence["regen_limit"] = KinematicEvidence(
            "regen_limit", "regen_max_power_w", cap, cap_sd, math.inf,
            "plateau of the regenerated power: share by which a cap lowers the braking blocks' residual "
            f"sum of squares (a recovery scale and the mass free); the cap bites on {fit.cap_share:.0%} of "
            f"{fit.blocks} blocks; the highest regenerated power expected is {fit.expected_max_w / 1e6:.2f} MW",
            float(red), named, reason, uses(biting))
    # adhesion from the acceleration ceilings, with the mass as estimated
    mass_train = train
    if "mass_offset" in evidence and evidence["mass_offset"].named:
        mass_train = train.with_effects(mass_offset_kg=evidence["mass_offset"].value)
    ceilings = [c for c in (acceleration_ceiling(m, mass_train) for m in models) if c is not None]
    full = [c for c in ceilings if c.above_corner >= settings.adhesion_full_power]
    if full:
        ratio = float(np.median([c.below_corner / c.above_corner for c in full]))
        force = float(np.median([c.force_n for c in full]))
        spread = float(np.std([c.force_n for c in full])) if len(full) > 1 else 0.02 * force
        named = (ratio <= settings.adhesion_max_ratio
                 and force < settings.adhesion_max_ratio * train.traction.max_force_n)
        reason = ("passes" if named else
                  f"the ceiling below the corner speed is {ratio:.0%} of the one above it "
                  f"(over {settings.adhesion_max_ratio:.0%})")
        evidence["adhesion_limit"] = KinematicEvidence(
            "adhesion_limit", "adhesion_max_force_n", force if named else math.inf, max(spread, 0.01 * force),
            math.inf, "acceleration ceilings: the needed traction's 98th percentile over the capacity, below "
            "the corner speed (force limit) against above it (power limit), median over the runs at full power",
            ratio, bool(named), reason,
            tuple(p for c in full for p in (PhaseUse(c.run_id, "full traction, force-limited speeds", c.below_s),
                                           PhaseUse(c.run_id, "full traction, power-limited speeds", c.above_s))))
    else:
        evidence["adhesion_limit"] = KinematicEvidence(
            "adhesion_limit", "adhesion_max_force_n", math.inf, math.inf, math.inf,
            "acceleration ceilings", math.nan, False,
            f"no run reaches {settings.adhesion_full_power:.0%} of the traction power: no full-traction phase")
    scale, scale_sd, coast_uses = coasting_resistance(models, mass_train)
    evidence["resistance_from_coasting"] = KinematicEvidence(
        "resistance_from_coasting", "resistance_scale", scale, scale_sd, 1.0,
        "coasting: m k a - W against -R, least squares; 1 = the calibrated resistance", scale, False,
        "reported only: resistance and mass trade in coasting (R / m)", tuple(coast_uses))
    return EvidenceResult(evidence, fit, notes)

"""The reference's own model of the train on the line, written again from the paper's equations
(Nespoulous et al. 2021, eqs. 1-11) and the project's choices (docs/model.md), from the plain data
of the line, the train and the wind — it imports no engine code (:mod:`train_advisory.planning.reference`).

- **forces**: traction ``u min(F_T, P_T/v)`` (and the adhesion cap), braking demand
  ``|u| (min(F_D, P_D/v) + F_pn)`` met by the electric brake first and the pneumatic for the rest,
  Davis ``A + B v + C (v - v_w)|v - v_w|`` with the wind (eq. 3), tunnel drag ``c v|v|``, curve
  ``m g k / R`` and weight ``-m g sin(theta)`` summed over the cars at their own positions (car
  centres ``(i + 1/2) L / n`` behind the head; eqs. 4-5), inertia ``m k_corr`` (eqs. 1, 6):
  :func:`accel_power`;
- **power** at the pantograph (eqs. 7-10): ``P_T / eta_T(P_T) + P_aux`` in traction, ``P_aux -
  eta_R(P_B) P_B`` in electric braking, ``P_aux`` coasting, with the efficiency factors; net
  energy ``E = int P dt`` (eq. 11, integrated by :mod:`.integrator`);
- the **speed limit for the whole train** (the lowest limit under it, capped by the train's
  maximum speed), and every ``ModelEffects`` term the simulator uses (tunnel drag by the share of
  cars in tunnels, mass offset, auxiliaries following traction, a cap on what the catenary takes
  back, a wind offset, an adhesion cap, ``eta_T`` rising with speed) — so no train is refused;
- the **zones of a real line** (``model/zones.py``), computed here from the zone lists: no traction
  and no power at the pantograph while a pantograph is in a neutral section, no recovery where
  regeneration is off (the electric brake rheostatic in both), a traction power cap from a
  pantograph power limit (the efficiency line's quadratic solved in closed form), and traction
  and the whole braking demand under ``adhesion m_adh g`` on a low-adhesion stretch, with its
  kinks in speed.
  Not modelled: the clamps of the efficiency lines (``eta_T`` to [0.05, 1], ``eta_R`` to [0, 1])
  as kinks (they are applied, but a step may straddle them), and a regenerative power cap as a
  kink of the energy integrand (applied, not stepped onto).

The per-car sums are exact piecewise-linear functions of the head position, tabulated once
(:func:`track_pieces`) between their breakpoints, so the integrator can end its sub-steps on them;
the forces have kinks in speed (:func:`kink_speeds`) that it steps onto.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from train_advisory._jit import jit
from train_advisory.model.line import Direction, Line
from train_advisory.model.train import Train
from train_advisory.model.wind import WindProfile
from train_advisory.units import STANDARD_GRAVITY_MPS2 as G

MERGE_M = 1e-6            # breakpoints closer than this are one
NO_LIMIT_MPS = 150.0      # the top of the speed grid where neither the line nor the train sets one

# the train as one float array (the compiled functions' argument)
(T_MASS, T_INERTIA, T_A, T_B, T_C, T_FT, T_PT, T_FE, T_PE, T_FPN, T_ETA_A, T_ETA_B, T_ETA_F, T_REC_C,
 T_REC_D, T_REC_F, T_AUX, T_CURVE_K, T_TUNNEL_EXTRA, T_WIND_OFFSET, T_AUX_K, T_REGEN_MAX, T_ADHESION,
 T_ETA_V, N_TRAIN) = range(25)
# one row per piece of track between two breakpoints of the per-car sums
# and the line's zones (model/zones.py): the most mechanical traction power, whether the pantograph
# has power, whether braking energy is recovered, the most traction or braking force
(P_ANCHOR, P_SIN, P_CURV0, P_CURV1, P_WIND0, P_WIND1, P_TUNNEL_C, P_TUNNEL_F, P_LIMIT, P_POWER_CAP, P_SUPPLY,
 P_REGEN, P_ADHESION, N_PIECE) = range(14)


class WindAlongRun(NamedTuple):
    """The wind as the run meets it: positions along the run and the wind there (+ tailwind)."""

    position_m: np.ndarray
    along_run_mps: np.ndarray


class TrackPieces(NamedTuple):
    """The per-car sums as a table: the sorted breakpoints and one row per piece between them."""

    knots: np.ndarray       # the breakpoints (m); piece i is [knots[i-1], knots[i])
    pieces: np.ndarray      # one row per piece, the P_* columns


def train_vector(train: Train, direction: Direction = Direction.INCREASING) -> np.ndarray:
    """The train's parameters as the compiled code reads them (SI), for a run towards
    ``direction``: the wind offset is along increasing chainage, the compiled code's along the run."""
    fx = train.effects
    m = train.mass_kg + fx.mass_offset_kg
    tp = np.zeros(N_TRAIN)
    tp[T_MASS], tp[T_INERTIA] = m, m * train.rotating_mass_factor
    tp[T_A], tp[T_B], tp[T_C] = train.davis.a_n, train.davis.b_n_per_mps, train.davis.c_n_per_mps2
    tp[T_FT], tp[T_PT] = train.traction.max_force_n, train.traction.max_power_w
    tp[T_FE], tp[T_PE] = train.electric_brake.max_force_n, train.electric_brake.max_power_w
    tp[T_FPN] = train.pneumatic_brake_force_n
    tp[T_ETA_A], tp[T_ETA_B] = train.traction_efficiency.slope_per_w, train.traction_efficiency.intercept
    tp[T_ETA_F] = train.traction_efficiency_factor
    tp[T_REC_C], tp[T_REC_D] = train.recovery_efficiency.slope_per_w, train.recovery_efficiency.intercept
    tp[T_REC_F] = train.recovery_efficiency_factor
    tp[T_AUX], tp[T_CURVE_K] = train.aux_power_w, train.curve_resistance_k_m
    tp[T_TUNNEL_EXTRA] = fx.tunnel_extra_c_n_per_mps2
    tp[T_WIND_OFFSET] = fx.wind_offset_mps if direction is Direction.INCREASING else -fx.wind_offset_mps
    tp[T_AUX_K], tp[T_REGEN_MAX] = fx.aux_per_traction_power, fx.regen_max_power_w
    tp[T_ADHESION], tp[T_ETA_V] = fx.adhesion_max_force_n, fx.traction_efficiency_per_mps
    return tp


def _tunnel_drag_coefficient(train: Train, cross_section_m2: float | None) -> float:
    """The train's tunnel drag ``c`` for a tunnel: linear between its tabulated cross-sections,
    clamped outside; 0 without data."""
    if cross_section_m2 is None or not train.tunnel_resistance:
        return 0.0
    pts = sorted((r.cross_section_m2, r.c_n_per_mps2) for r in train.tunnel_resistance)
    xs, cs = np.array([p[0] for p in pts]), np.array([p[1] for p in pts])
    return float(np.interp(cross_section_m2, xs, cs))


def _wind_as_run(line: Line, wind: WindProfile | None) -> WindAlongRun:
    """The wind along the run: a wind file is in the line's chainage."""
    if wind is None:
        return WindAlongRun(np.array([0.0]), np.array([0.0]))
    pos, w = np.asarray(wind.position_m, float), np.asarray(wind.along_track_mps, float)
    if line.direction is Direction.DECREASING:
        return WindAlongRun(np.ascontiguousarray(line.length_m - pos[::-1]), np.ascontiguousarray(-w[::-1]))
    return WindAlongRun(pos, w)


def _car_terms(line: Line, train: Train, wind_pos, wind_val, head: np.ndarray) -> np.ndarray:
    """Means over the cars at head positions ``head``: sin(slope), 1/R, wind, tunnel c, share of
    cars in a tunnel. A car behind the line origin sees the origin's values."""
    offsets = (np.arange(train.cars) + 0.5) * train.length_m / train.cars
    starts, ratios = line.gradients.starts_m, line.gradients.values
    sines = ratios / np.sqrt(1.0 + ratios * ratios)
    tunnel_c = [_tunnel_drag_coefficient(train, t.cross_section_m2) for t in line.tunnels]
    out = np.zeros((len(head), 5))
    for off in offsets:
        x = np.maximum(head - off, 0.0)
        out[:, 0] += sines[np.clip(np.searchsorted(starts, x, side="right") - 1, 0, len(sines) - 1)]
        for c in line.curves:
            inside = (x >= c.start_m) & (x < c.end_m)
            span = max(c.end_m - c.start_m, 1e-12)
            out[:, 1] += np.where(inside, c.curvature_start_per_m
                                  + (x - c.start_m) / span * (c.curvature_end_per_m - c.curvature_start_per_m), 0.0)
        out[:, 2] += np.interp(x, wind_pos, wind_val)
        for t, c in zip(line.tunnels, tunnel_c):
            inside = (x >= t.start_m) & (x < t.end_m)
            out[:, 3] += np.where(inside, c, 0.0)
            out[:, 4] += np.where(inside, 1.0, 0.0)
    return out / train.cars


def _whole_train_limit(line: Line, train: Train, head: np.ndarray) -> np.ndarray:
    """The lowest line limit anywhere under the train (head at ``head``, tail ``L`` behind), capped
    by the train's maximum speed. A head behind the origin counts as at the origin."""
    x = np.maximum(head, 0.0)
    starts, values = line.speed_limits.starts_m, line.speed_limits.values
    ends = np.append(starts[1:], np.inf)
    limit = np.full(len(x), np.inf)
    for a, b, value in zip(starts, ends, values):
        under = (x >= a) & (x - train.length_m < b)
        limit = np.where(under, np.minimum(limit, value), limit)
    if train.max_speed_mps is not None:
        limit = np.minimum(limit, train.max_speed_mps)
    return limit


def _traction_power_cap_w(train: Train, pantograph_limit_w: float) -> float:
    """The mechanical traction power P whose drawn power ``P / eta(P) + P_aux + k P`` (eta linear
    in P, ``eta = (a P + b) f``) equals the limit: the positive root of
    ``k f a P^2 + (1 + k f b - (L - P_aux) f a) P - (L - P_aux) f b = 0``, within [0, P_T]."""
    room = pantograph_limit_w - train.aux_power_w
    if room <= 0.0:
        return 0.0
    a, b = train.traction_efficiency.slope_per_w, train.traction_efficiency.intercept
    f, k = train.traction_efficiency_factor, train.effects.aux_per_traction_power
    qa, qb, qc = k * f * a, 1.0 + k * f * b - room * f * a, -room * f * b
    root = -qc / qb if abs(qa) < 1e-30 else (-qb + math.sqrt(qb * qb - 4.0 * qa * qc)) / (2.0 * qa)
    return float(min(max(root, 0.0), train.traction.max_power_w))


def _zone_columns(line: Line, train: Train, head: np.ndarray) -> np.ndarray:
    """(P_POWER_CAP, P_SUPPLY, P_REGEN, P_ADHESION) at head positions ``head``: a supply zone
    acts while a pantograph (``pantograph_offsets_m`` behind the head; none given: any point of
    the train) is inside it, a low-adhesion stretch while any point of the train is on it."""
    out = np.tile(np.array([np.inf, 1.0, 1.0, np.inf]), (len(head), 1))
    zones = line.zones
    pantographs = train.pantograph_offsets_m

    def in_zone(start_m, end_m, whole_train):
        if pantographs and not whole_train:
            return np.any([(head - o >= start_m) & (head - o < end_m) for o in pantographs], axis=0)
        return (head >= start_m) & (head - train.length_m < end_m)

    for z in zones.neutral_sections:
        m = in_zone(z.start_m, z.end_m, False)
        out[m, 0] = 0.0
        out[m, 1] = 0.0
        out[m, 2] = 0.0
    for z in zones.regeneration_off:
        out[in_zone(z.start_m, z.end_m, False), 2] = 0.0
    for z in zones.power_limits:
        m = in_zone(z.start_m, z.end_m, False)
        out[m, 0] = np.minimum(out[m, 0], _traction_power_cap_w(train, z.max_power_w))
    adhesive_mass = train.mass_kg + train.effects.mass_offset_kg if train.adhesive_mass_kg is None \
        else train.adhesive_mass_kg
    for z in zones.low_adhesion:
        m = in_zone(z.start_m, z.end_m, True)
        out[m, 3] = np.minimum(out[m, 3], z.adhesion * adhesive_mass * G)
    return out


def _zone_knots(line: Line, train: Train) -> list[float]:
    pts: list[float] = []
    shifts = train.pantograph_offsets_m
    for z in (*line.zones.neutral_sections, *line.zones.regeneration_off, *line.zones.power_limits):
        pts += [z.start_m + o for o in shifts] + [z.end_m + o for o in shifts] if shifts else \
            [z.start_m, z.end_m + train.length_m]
    for z in line.zones.low_adhesion:
        pts += [z.start_m, z.end_m + train.length_m]
    return pts


def track_pieces(line: Line, train: Train, wind: WindProfile | None) -> TrackPieces:
    """The per-car sums as exact piecewise-linear functions of the head position: the sorted
    breakpoints ``knots`` (where a car centre crosses a gradient change, a curve end, a tunnel
    portal, a wind point or the origin; where the whole-train limit changes) and one row per
    piece (``P_*`` columns). Piece ``i`` is ``[knots[i-1], knots[i])``; piece 0 and the last extend
    to infinity."""
    wind_pos, wind_val = _wind_as_run(line, wind)
    offsets = (np.arange(train.cars) + 0.5) * train.length_m / train.cars
    base = [np.zeros(1), line.gradients.starts_m, wind_pos]
    base += [np.array([c.start_m, c.end_m]) for c in line.curves]
    base += [np.array([t.start_m, t.end_m]) for t in line.tunnels]
    base = np.concatenate(base)
    lim_starts = line.speed_limits.starts_m
    knots = np.concatenate([(base[:, None] + offsets[None, :]).ravel(), lim_starts,
                            lim_starts[1:] + train.length_m, np.array(_zone_knots(line, train), dtype=float)])
    knots = np.unique(knots)
    knots = knots[np.concatenate([[True], np.diff(knots) > MERGE_M])]
    lo = np.concatenate([[knots[0] - 2.0], knots])            # each piece's start (a finite stand-in
    hi = np.concatenate([knots, [knots[-1] + 2.0]])           # for the two infinite ones)
    q1, q2 = lo + 0.25 * (hi - lo), lo + 0.75 * (hi - lo)
    f1 = _car_terms(line, train, wind_pos, wind_val, q1)
    f2 = _car_terms(line, train, wind_pos, wind_val, q2)
    slope = (f2 - f1) / (q2 - q1)[:, None]
    slope[0], slope[-1] = 0.0, 0.0                            # the outer pieces hold their values
    pieces = np.zeros((len(lo), N_PIECE))
    pieces[:, P_ANCHOR] = lo
    pieces[:, P_SIN] = 0.5 * (f1[:, 0] + f2[:, 0])             # constant in a piece
    pieces[:, P_CURV1], pieces[:, P_WIND1] = slope[:, 1], slope[:, 2]
    pieces[:, P_CURV0] = f1[:, 1] - slope[:, 1] * (q1 - lo)
    pieces[:, P_WIND0] = f1[:, 2] - slope[:, 2] * (q1 - lo)
    pieces[0, P_CURV0], pieces[-1, P_CURV0] = f1[0, 1], f1[-1, 1]
    pieces[0, P_WIND0], pieces[-1, P_WIND0] = f1[0, 2], f1[-1, 2]
    pieces[:, P_TUNNEL_C], pieces[:, P_TUNNEL_F] = 0.5 * (f1[:, 3] + f2[:, 3]), 0.5 * (f1[:, 4] + f2[:, 4])
    pieces[:, P_LIMIT] = _whole_train_limit(line, train, 0.5 * (lo + hi))
    pieces[:, P_POWER_CAP:P_ADHESION + 1] = _zone_columns(line, train, 0.5 * (lo + hi))
    return TrackPieces(knots, pieces)


@jit
def piece_at(knots, s):
    """The piece holding head position ``s``."""
    return np.searchsorted(knots, s, side="right")


@jit
def accel_power(tp, pieces, p, s, v, u):
    """Acceleration and net electric power (+ drawn) at (s, v >= 0) under command u in piece p."""
    d = s - pieces[p, P_ANCHOR]
    sin_slope = pieces[p, P_SIN]
    curvature = pieces[p, P_CURV0] + pieces[p, P_CURV1] * d
    wind = pieces[p, P_WIND0] + pieces[p, P_WIND1] * d + tp[T_WIND_OFFSET]
    tunnel_c = pieces[p, P_TUNNEL_C] + tp[T_TUNNEL_EXTRA] * pieces[p, P_TUNNEL_F]
    m = tp[T_MASS]
    rel = v - wind
    resist = (tp[T_A] + tp[T_B] * v + tp[T_C] * rel * abs(rel) + tunnel_c * v * v
              + m * G * tp[T_CURVE_K] * curvature)
    weight = -m * G * sin_slope
    f_t = 0.0
    f_e = 0.0
    f_p = 0.0
    if u > 0.0:
        p_max = min(tp[T_PT], pieces[p, P_POWER_CAP])
        cap = tp[T_FT] if v * tp[T_FT] <= p_max else p_max / v
        cap = min(cap, tp[T_ADHESION], pieces[p, P_ADHESION])
        f_t = u * cap
    elif u < 0.0:
        e_cap = tp[T_FE] if v * tp[T_FE] <= tp[T_PE] else tp[T_PE] / v
        demand = -u * min(e_cap + tp[T_FPN], pieces[p, P_ADHESION])
        f_e = demand if demand < e_cap else e_cap
        f_p = demand - f_e
    accel = (f_t - f_e - f_p - resist + weight) / tp[T_INERTIA]
    if pieces[p, P_SUPPLY] == 0.0:
        return accel, 0.0     # a neutral section: nothing at the pantograph
    if pieces[p, P_REGEN] == 0.0:
        f_e = 0.0             # rheostatic: the electric brake's energy is not recovered
    power = tp[T_AUX]
    p_t = f_t * v
    if p_t > 0.0:
        eta = (tp[T_ETA_A] * p_t + tp[T_ETA_B] + tp[T_ETA_V] * v) * tp[T_ETA_F]
        eta = min(max(eta, 0.05), 1.0)
        power += p_t / eta + tp[T_AUX_K] * p_t
    p_b = f_e * v
    if p_b > 0.0:
        eta = min(max((tp[T_REC_C] * p_b + tp[T_REC_D]) * tp[T_REC_F], 0.0), 1.0)
        power -= eta * p_b
        # the cap is on what the catenary takes back, after the auxiliaries are fed
        if power < -tp[T_REGEN_MAX]:
            power = -tp[T_REGEN_MAX]
    return accel, power


@jit
def kink_speeds(tp, pieces, p, u):
    """Speeds where the forces under u in piece p have a kink (0: none): traction or electric
    braking turning power-limited, the pneumatic brake starting to act, and on a low-adhesion
    piece the braking capacity reaching the adhesion (k3) and the electric brake meeting the
    capped demand (k4)."""
    k1 = 0.0
    k2 = 0.0
    k3 = 0.0
    k4 = 0.0
    if u > 0.0:
        f_max = min(tp[T_FT], tp[T_ADHESION], pieces[p, P_ADHESION])
        p_max = min(tp[T_PT], pieces[p, P_POWER_CAP])
        if f_max > 0.0 and p_max > 0.0:
            k1 = p_max / f_max
    elif u < 0.0:
        if tp[T_FE] > 0.0:
            k1 = tp[T_PE] / tp[T_FE]
        if u > -1.0 and tp[T_FPN] > 0.0:
            # demand -u (e_cap + F_pn) = e_cap  <=>  e_cap = -u F_pn / (1 + u); e_cap = P_D / v above k1
            need = -u * tp[T_FPN] / (1.0 + u)
            if need < tp[T_FE]:
                k2 = tp[T_PE] / need
        adhesion = pieces[p, P_ADHESION]
        if adhesion < tp[T_FE] + tp[T_FPN]:
            # P_D / v + F_pn = F_adh, and P_D / v = -u F_adh
            if adhesion > tp[T_FPN]:
                k3 = tp[T_PE] / (adhesion - tp[T_FPN])
            k4 = tp[T_PE] / (-u * adhesion)
    return k1, k2, k3, k4


"""An independent optimum of the plan's problem: dynamic programming over (position, speed).

CMA-ES gives no certificate, so its plan is checked against this solver. It shares **no code
with the engine**: the model is written here again from the paper's equations (Nespoulous et
al. 2021, eqs. 1-11) and the project's choices (docs/model.md), from the plain data of the
line, the train and the wind — no import of ``sim/``, ``model/forces.py``, ``model/energy.py``,
``model/track_profile.py`` or of any module that reaches them (``tests/test_architecture.py``
walks the import graph). What it re-implements:

- **forces**: traction ``u min(F_T, P_T/v)`` (and the adhesion cap), braking demand
  ``|u| (min(F_D, P_D/v) + F_pn)`` met by the electric brake first and the pneumatic for the rest,
  Davis ``A + B v + C (v - v_w)|v - v_w|`` with the wind (eq. 3), tunnel drag ``c v|v|``, curve
  ``m g k / R`` and weight ``-m g sin(theta)`` summed over the cars at their own positions (car
  centres ``(i + 1/2) L / n`` behind the head; eqs. 4-5), inertia ``m k_corr`` (eqs. 1, 6);
- **power** at the pantograph (eqs. 7-10): ``P_T / eta_T(P_T) + P_aux`` in traction, ``P_aux -
  eta_R(P_B) P_B`` in electric braking, ``P_aux`` coasting, with the efficiency factors; net
  energy ``E = int P dt`` (eq. 11);
- the **speed limit for the whole train** (the lowest limit under it, capped by the train's
  maximum speed), and every ``ModelEffects`` term the simulator uses (tunnel drag by the share of
  cars in tunnels, mass offset, auxiliaries following traction, a cap on what the catenary takes
  back, a wind offset, an adhesion cap, ``eta_T`` rising with speed) — so no train is refused.
  Not modelled: the clamps of the efficiency lines (``eta_T`` to [0.05, 1], ``eta_R`` to [0, 1])
  as kinks (they are applied, but a step may straddle them), and a regenerative power cap as a
  kink of the energy integrand (applied, not stepped onto).

**Its integrator** (:func:`_segment`) runs in *position*: the state ``(w = v^2/2, t, E)`` with
``dw/ds = a``, ``dt/ds = 1/v``, ``dE/ds = P/v``, RK4 on sub-steps (``substeps`` per segment) that
never straddle a breakpoint of the per-car sums (its own table of pieces, :func:`track_pieces`),
no step longer than ``0.5 / substeps`` of ``w / |a|`` (so the low-speed ends are resolved), and
RK4 steps in *speed* (``ds/dv = v/a``) onto the speeds where the forces have kinks (traction and
electric braking turning power-limited, the pneumatic brake starting) and below
``V_SWITCH_MPS``: from a standstill, and the final stop down to ``v = 0`` exactly. It agrees with
the engine to 1e-5 % in energy on the same commands (``tests/planning/test_reference.py``).

**The DP.** Stages are the segment boundaries of the plan's problem; the state is the speed at a
boundary, on a grid of ``speed_step_mps`` from 0 up to the highest *feasible* speed there (the
whole-train limit, or lower where the braking curve to a lower limit or to the stop bounds it,
found by bisection: :func:`_feasible_tops`), which is the last node. The decision is the plan's:
one ``u`` per segment. Backwards, ``V_k(v) = min_u E + lambda T + V_{k+1}(v_end)`` over
``n_controls`` levels of ``u`` evenly spread over [-1, 1], ``V_{k+1}`` interpolated linearly in
speed (infeasible next to an infeasible node); the transitions do not depend on ``lambda``, so
they are integrated once per grid. **The final stop is exact:** on the last segment ``u`` is
found by bisection so the train stops at the destination (to 1 mm), the stop integrated in speed
to ``v = 0``. Forwards, from the exact start state at the real (off-grid) speeds: on each segment
the best level, then a golden-section search for a continuous ``u`` between its neighbours, with
the same integrator — so the answer is a run of this integrator, a command of the plan's own
decision space (continuous, segment-constant ``u``). ``lambda`` (J per s) is bisected until the
running time meets the schedule from below; where ``T(lambda)`` jumps, the fast policy up to a
segment and the slow one after it (the segment bisected) gives a run closer to the schedule.

**The DP under the driveability rule** (``solve_reference(..., rule=DriveabilityRule(...))``,
:func:`_solve_under_rule`). The free optimum chatters (power and coasting alternating from one
segment to the next at cruise), which no driver can follow, so a plan made driveable is measured
against the optimum under the *same* rule (the kinds and the rule: :mod:`drive_rule`, shared with
the phase search and free of engine code). The state at a boundary also carries the kind of the
segment before it (power, hold, coast, brake) and how many segments of that kind end there
(counted up to the most any boundary needs). Two things make the answer meet the rule:

- **no short phase**: a change of kind is allowed only after a phase that is certainly no
  shorter than ``min_phase_s`` on *any* run, each segment taking at least its length over the
  highest limit on it (:func:`phase_minimum_segments`); the final stop (a last phase of braking)
  is exempt, a last phase of another kind must be long too. This is stricter than the rule, which
  lets ``max_short_share`` of the phases be short, and, below the limit, than the phase's real
  duration: the answer is optimal over a slightly smaller set (its price is not estimated by
  refinement; on the journeys measured the answer costs no more than the free optimum to within
  the grid error, docs/optimiser.md);
- **a price per change of kind** ``mu`` (J; the Lagrangian relaxation of the changes-per-minute
  constraint, a jerk penalty): the DP minimises ``E + lambda T + mu N``. ``mu`` = 0 first (the
  phase minimum alone may be enough); else, from the coarser grid's price (halved or doubled) or
  from 1e5 J (raised 4x), it is bracketed and bisected geometrically to within 15 % (down to
  2.5e4 J): the smallest price found whose run meets the rule.

The transitions are the free DP's (they do not depend on the kind): only the backward pass
(:func:`_backward_rule`, each transition's cell in the next speed grid found once) and the forward
pass (:func:`_forward_rule`) carry the state; the forward pass's golden section stays inside the
band of the kind the DP chose (:func:`drive_rule.kind_bands`), so the run has the DP's phases.
``lambda`` meets the schedule as in the free DP (searched from the last price's ``lambda``; to
0.5 s while ``mu`` is searched, to ``time_tolerance_s`` at the chosen ``mu``) and the energy is
corrected to the exact schedule the same way. **Why it is near the optimum under the rule:** the
run minimises ``E + lambda T + mu N`` over the DP's runs, so any such run with ``N' <= N``
changes in the same time uses at least as much energy (``E' >= E + mu (N - N')``), up to the grid
error — no run as driveable is cheaper; and since ``N`` may lie below the rule's ``N_max``, weak
duality gives a lower bound ``E(T_s) - mu (N_max - N)`` for any run with at most ``N_max``
changes (:attr:`ReferenceSolution.lagrangian_bound_j`; equal to the energy where ``mu`` = 0).
The error estimate is the free DP's: the same problem, under the same rule, on the next two
coarser grids (each grid its own ``mu`` and ``lambda``, the coarser answer starting the finer's
searches).

**What its energy is.** A feasible run of the plan's problem (under the limit, stopped at the
destination, not late), so with an exact integrator its energy is an *upper bound* on the
optimum the plan searches for; ``energy_at_schedule_j`` corrects it to the exact scheduled time
to first order (``E + lambda (T - T_s)``, the run being at most a little early). How far above the
optimum it is, is measured by refinement (:func:`solve_with_error`: the same problem on the next
two coarser grids, :class:`ReferenceWithError`), and the engine re-simulates the command
(:mod:`train_advisory.planning.gap`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from train_advisory._jit import jit
from train_advisory.model.line import Direction, Line
from train_advisory.model.train import Train
from train_advisory.model.wind import WindProfile
from train_advisory.planning.drive_rule import DriveabilityRule, RuleCheck, check_rule, kind_bands, kinds_of
from train_advisory.units import J_PER_KWH
from train_advisory.units import STANDARD_GRAVITY_MPS2 as G

INF = 1e300
V_SWITCH_MPS = 1.0        # below this the integrator steps in speed (standstill start, final stop)
SPEED_STEPS_END = 8       # RK4 steps in speed over [0, V_SWITCH_MPS]
STOP_TOLERANCE_M = 1e-3   # the final stop lands this close to the destination
GOLDEN_ITERATIONS = 24    # golden-section steps of the forward pass's command (0.618^24 ~ 1e-5)
MERGE_M = 1e-6            # breakpoints closer than this are one
NO_LIMIT_MPS = 150.0      # the top of the speed grid where neither the line nor the train sets one

# the train as one float array (the compiled functions' argument)
(T_MASS, T_INERTIA, T_A, T_B, T_C, T_FT, T_PT, T_FE, T_PE, T_FPN, T_ETA_A, T_ETA_B, T_ETA_F, T_REC_C,
 T_REC_D, T_REC_F, T_AUX, T_CURVE_K, T_TUNNEL_EXTRA, T_WIND_OFFSET, T_AUX_K, T_REGEN_MAX, T_ADHESION,
 T_ETA_V, N_TRAIN) = range(25)
# one row per piece of track between two breakpoints of the per-car sums
P_ANCHOR, P_SIN, P_CURV0, P_CURV1, P_WIND0, P_WIND1, P_TUNNEL_C, P_TUNNEL_F, P_LIMIT, N_PIECE = range(10)
# what a segment integration ended with
REACHED, STOPPED, OVERSPEED, STALLED = 0, 1, 2, 3


# -- the model, from the plain data -------------------------------------------------------------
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


def _wind_as_run(line: Line, wind: WindProfile | None) -> tuple[np.ndarray, np.ndarray]:
    """The wind (positions, + tailwind) along the run: a wind file is in the line's chainage."""
    if wind is None:
        return np.array([0.0]), np.array([0.0])
    pos, w = np.asarray(wind.position_m, float), np.asarray(wind.along_track_mps, float)
    if line.direction is Direction.DECREASING:
        return np.ascontiguousarray(line.length_m - pos[::-1]), np.ascontiguousarray(-w[::-1])
    return pos, w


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


def track_pieces(line: Line, train: Train, wind: WindProfile | None) -> tuple[np.ndarray, np.ndarray]:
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
                            lim_starts[1:] + train.length_m])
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
    return knots, pieces


@jit
def _piece(knots, s):
    """The piece holding head position ``s``."""
    return np.searchsorted(knots, s, side="right")


@jit
def _accel_power(tp, pieces, p, s, v, u):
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
        cap = tp[T_FT] if v * tp[T_FT] <= tp[T_PT] else tp[T_PT] / v
        if cap > tp[T_ADHESION]:
            cap = tp[T_ADHESION]
        f_t = u * cap
    elif u < 0.0:
        e_cap = tp[T_FE] if v * tp[T_FE] <= tp[T_PE] else tp[T_PE] / v
        demand = -u * (e_cap + tp[T_FPN])
        f_e = demand if demand < e_cap else e_cap
        f_p = demand - f_e
    accel = (f_t - f_e - f_p - resist + weight) / tp[T_INERTIA]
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
def _kink_speeds(tp, u):
    """Speeds where the forces under u have a kink (0: none): traction or electric braking
    turning power-limited, the pneumatic brake starting to act."""
    k1 = 0.0
    k2 = 0.0
    if u > 0.0:
        f_max = tp[T_FT] if tp[T_FT] < tp[T_ADHESION] else tp[T_ADHESION]
        if f_max > 0.0:
            k1 = tp[T_PT] / f_max
    elif u < 0.0:
        if tp[T_FE] > 0.0:
            k1 = tp[T_PE] / tp[T_FE]
        if u > -1.0 and tp[T_FPN] > 0.0:
            # demand -u (e_cap + F_pn) = e_cap  <=>  e_cap = -u F_pn / (1 + u); e_cap = P_D / v above k1
            need = -u * tp[T_FPN] / (1.0 + u)
            if need < tp[T_FE]:
                k2 = tp[T_PE] / need
    return k1, k2


@jit
def _position_step(tp, pieces, p, s, w, u, h):
    """One RK4 step of length h in position on (w, t, E) inside piece p. Returns (ok, w, dt, dE);
    not ok when a stage's w is not positive."""
    v = math.sqrt(2.0 * w)
    a, pw = _accel_power(tp, pieces, p, s, v, u)
    k1w, k1t, k1e = a, 1.0 / v, pw / v
    w2 = w + 0.5 * h * k1w
    if w2 <= 0.0:
        return False, 0.0, 0.0, 0.0
    v = math.sqrt(2.0 * w2)
    a, pw = _accel_power(tp, pieces, p, s + 0.5 * h, v, u)
    k2w, k2t, k2e = a, 1.0 / v, pw / v
    w3 = w + 0.5 * h * k2w
    if w3 <= 0.0:
        return False, 0.0, 0.0, 0.0
    v = math.sqrt(2.0 * w3)
    a, pw = _accel_power(tp, pieces, p, s + 0.5 * h, v, u)
    k3w, k3t, k3e = a, 1.0 / v, pw / v
    w4 = w + h * k3w
    if w4 <= 0.0:
        return False, 0.0, 0.0, 0.0
    v = math.sqrt(2.0 * w4)
    a, pw = _accel_power(tp, pieces, p, s + h, v, u)
    k4w, k4t, k4e = a, 1.0 / v, pw / v
    w_new = w + h / 6.0 * (k1w + 2.0 * (k2w + k3w) + k4w)
    if w_new <= 0.0:
        return False, 0.0, 0.0, 0.0
    return True, w_new, h / 6.0 * (k1t + 2.0 * (k2t + k3t) + k4t), h / 6.0 * (k1e + 2.0 * (k2e + k3e) + k4e)


@jit
def _speed_step(tp, knots, pieces, p_fixed, s, v, u, dv):
    """One RK4 step in speed from v to v + dv on (s, t, E): ds/dv = v/a, dt/dv = 1/a, dE/dv = P/a.
    ``p_fixed`` >= 0: the piece to use (a step known to stay in it); < 0: looked up per stage.
    Returns (ok, s, dt, dE); not ok when the acceleration has not the sign of dv."""
    ds = 0.0
    k_s = np.zeros(4)
    k_t = np.zeros(4)
    k_e = np.zeros(4)
    for i in range(4):
        frac = 0.0 if i == 0 else (0.5 if i < 3 else 1.0)
        si = s + frac * dv * (k_s[i - 1] if i > 0 else 0.0)
        vi = v + frac * dv
        if vi < 0.0:
            vi = 0.0
        p = p_fixed if p_fixed >= 0 else _piece(knots, si)
        a, pw = _accel_power(tp, pieces, p, si, vi, u)
        if a * dv <= 0.0:
            return False, s, 0.0, 0.0
        k_s[i] = vi / a
        k_t[i] = 1.0 / a
        k_e[i] = pw / a
    ds = dv / 6.0 * (k_s[0] + 2.0 * (k_s[1] + k_s[2]) + k_s[3])
    return (True, s + ds, dv / 6.0 * (k_t[0] + 2.0 * (k_t[1] + k_t[2]) + k_t[3]),
            dv / 6.0 * (k_e[0] + 2.0 * (k_e[1] + k_e[2]) + k_e[3]))


@jit
def _segment(tp, knots, pieces, nodes, node_piece, i0, i1, s0, v0, u, eta, allow_stop, enforce_limit=True):
    """Integrate from head position s0 (in the sub-step grid ``nodes[i0..i1]``) at speed v0 under
    command u to ``nodes[i1]``, or to the stand when ``allow_stop``; with ``enforce_limit`` a
    speed over the limit at a sub-step end ends the run (OVERSPEED).

    Returns (status, s, v, t, E): REACHED at nodes[i1]; STOPPED at s (which may lie past nodes[i1]:
    a stop that began within the segment and ended beyond it); OVERSPEED or STALLED (slower than
    V_SWITCH_MPS without ``allow_stop``, or unable to start)."""
    s = s0
    v = v0
    t = 0.0
    e = 0.0
    s_end = nodes[i1]
    if v < V_SWITCH_MPS:
        # from (nearly) a standstill: steps in speed up to V_SWITCH_MPS
        dv = (V_SWITCH_MPS - v) / SPEED_STEPS_END
        for _ in range(SPEED_STEPS_END):
            ok, s, dt, de = _speed_step(tp, knots, pieces, -1, s, v, u, dv)
            if not ok:
                return STALLED, s, v, t, e
            v += dv
            t += dt
            e += de
        v = V_SWITCH_MPS
        if s >= s_end:
            return STALLED, s, v, t, e
    k1, k2 = _kink_speeds(tp, u)
    w = 0.5 * v * v
    i = i0
    while i < i1 and nodes[i + 1] <= s:
        i += 1
    while i < i1:
        x_end = nodes[i + 1]
        p = node_piece[i]
        limit = pieces[p, P_LIMIT] if enforce_limit else INF
        if v > limit + 1e-9:
            return OVERSPEED, s, v, t, e
        while s < x_end:
            h = x_end - s
            a0, _ = _accel_power(tp, pieces, p, s, v, u)
            if a0 != 0.0:
                h_max = eta * w / abs(a0)
                if h > h_max:
                    h = h_max if x_end - s - h_max > 1e-9 else x_end - s
            ok = False
            for _ in range(30):
                ok, w1, dt, de = _position_step(tp, pieces, p, s, w, u, h)
                if ok:
                    break
                h *= 0.5
            if not ok:
                return STALLED, s, v, t, e
            v1 = math.sqrt(2.0 * w1)
            # onto a kink of the forces in speed: a step in speed lands on it exactly
            kink = 0.0
            if k1 > 0.0 and (v - k1) * (v1 - k1) < 0.0:
                kink = k1
            if k2 > 0.0 and (v - k2) * (v1 - k2) < 0.0 and (kink == 0.0 or abs(k2 - v) < abs(kink - v)):
                kink = k2
            if kink > 0.0:
                ok_k, s_k, dt_k, de_k = _speed_step(tp, knots, pieces, p, s, v, u, kink - v)
                if ok_k and s < s_k < x_end:
                    if kink > limit + 1e-9:
                        return OVERSPEED, s_k, kink, t + dt_k, e + de_k
                    s, v, w = s_k, kink, 0.5 * kink * kink
                    t += dt_k
                    e += de_k
                    continue
            s = x_end if s + h >= x_end - 1e-9 else s + h
            if v1 > limit + 1e-9:
                return OVERSPEED, s, v1, t + dt, e + de
            t += dt
            e += de
            v = v1
            w = w1
            if v < V_SWITCH_MPS:
                if not allow_stop:
                    return STALLED, s, v, t, e
                # the stop: steps in speed to v = 0
                dv = -v / SPEED_STEPS_END
                for _ in range(SPEED_STEPS_END):
                    ok, s, dt, de = _speed_step(tp, knots, pieces, -1, s, v, u, dv)
                    if not ok:
                        return STALLED, s, v, t, e
                    v += dv
                    t += dt
                    e += de
                return STOPPED, s, 0.0, t, e
        i += 1
    return REACHED, s, v, t, e


@jit
def _final_stop(tp, knots, pieces, nodes, node_piece, i0, i1, v0, eta):
    """The u in [-1, 1] that stops the train at nodes[i1] from nodes[i0] at v0 (bisection on the
    stop position, to STOP_TOLERANCE_M). Returns (ok, u, t, E)."""
    dest = nodes[i1]
    st, s, _, t, e = _segment(tp, knots, pieces, nodes, node_piece, i0, i1, nodes[i0], v0, -1.0, eta, True)
    if st != STOPPED or s > dest + STOP_TOLERANCE_M:
        return False, 0.0, 0.0, 0.0          # cannot stop in time
    if s >= dest - STOP_TOLERANCE_M:
        return True, -1.0, t, e
    lo = -1.0
    hi = 1.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        st, s, _, t, e = _segment(tp, knots, pieces, nodes, node_piece, i0, i1, nodes[i0], v0, mid, eta, True)
        if st == STOPPED and abs(s - dest) <= STOP_TOLERANCE_M:
            return True, mid, t, e
        if st == OVERSPEED:
            hi = mid
        elif st == STOPPED and s < dest:
            lo = mid
        else:                                 # past the destination, or still running there
            hi = mid
        if hi - lo < 1e-12:
            break
    return False, 0.0, 0.0, 0.0


@jit
def _levels(tp, knots, pieces, nodes, node_piece, offsets, grid_v, grid_n, controls, eta, st_out, v_out, t_out,
            e_out):
    """Every segment but the last, from every grid speed (boundary 0: the start speed only; a
    stand, v = 0, is no state of a later boundary), under every control level: status and end
    speed. They bracket the commands that land on the next boundary's grid speeds."""
    n_seg = offsets.shape[0] - 1
    for k in range(n_seg - 1):
        i0 = offsets[k]
        i1 = offsets[k + 1] - 1
        for j in range(0 if k == 0 else 1, grid_n[k]):
            for c in range(controls.shape[0]):
                st, _, v, t, e = _segment(tp, knots, pieces, nodes, node_piece, i0, i1, nodes[i0], grid_v[k, j],
                                          controls[c], eta, False)
                st_out[k, j, c] = st
                v_out[k, j, c] = v
                t_out[k, j, c] = t
                e_out[k, j, c] = e


@jit
def _braking_feasible(tp, knots, pieces, nodes, node_piece, offsets, k, v, next_top, eta):
    """From speed v at boundary k, does full braking keep the train under the limit and, on the
    last segment, stop it at or before the destination, or else bring it to the next boundary
    no faster than ``next_top``? (Full braking gives the lowest speeds: if it fails, every u does.)"""
    n_seg = offsets.shape[0] - 1
    i0 = offsets[k]
    i1 = offsets[k + 1] - 1
    last = k == n_seg - 1
    st, s, v_end, _, _ = _segment(tp, knots, pieces, nodes, node_piece, i0, i1, nodes[i0], v, -1.0, eta, last)
    if last:
        return st == STOPPED and s <= nodes[i1] + STOP_TOLERANCE_M
    return st == REACHED and v_end <= next_top + 1e-9


@jit
def _feasible_tops(tp, knots, pieces, nodes, node_piece, offsets, limit_top, eta, top_out):
    """The highest speed at each boundary from which a feasible run to the stop exists (at most
    the limit there), backwards from the destination, by bisection: the DP's top grid node, so
    the value function is interpolated right up to where the braking curves bound it."""
    n_seg = offsets.shape[0] - 1
    top_out[n_seg] = 0.0
    next_top = 0.0
    for k in range(n_seg - 1, 0, -1):
        hi = limit_top[k]
        if _braking_feasible(tp, knots, pieces, nodes, node_piece, offsets, k, hi, next_top, eta):
            top_out[k] = hi
        else:
            lo = -1.0
            for i in range(1, 41):                  # a feasible speed below the limit
                v = hi * (1.0 - i / 40.0)
                if v > 0.0 and _braking_feasible(tp, knots, pieces, nodes, node_piece, offsets, k, v, next_top, eta):
                    lo = v
                    break
                hi = v
            if lo < 0.0:
                top_out[k] = limit_top[k]           # none found: the plain grid (its nodes will be infeasible)
            else:
                for _ in range(50):
                    mid = 0.5 * (lo + hi)
                    if _braking_feasible(tp, knots, pieces, nodes, node_piece, offsets, k, mid, next_top, eta):
                        lo = mid
                    else:
                        hi = mid
                top_out[k] = lo
        next_top = top_out[k]
    top_out[0] = limit_top[0]


@jit
def _final_transitions(tp, knots, pieces, nodes, node_piece, offsets, grid_v, grid_n, eta, ok_out, u_out, t_out,
                       e_out):
    """The exact stop on the last segment from each grid speed of its first boundary."""
    k = offsets.shape[0] - 2
    i0 = offsets[k]
    i1 = offsets[k + 1] - 1
    for j in range(0 if k == 0 else 1, grid_n[k]):
        ok, u, t, e = _final_stop(tp, knots, pieces, nodes, node_piece, i0, i1, grid_v[k, j], eta)
        ok_out[j] = ok
        u_out[j] = u
        t_out[j] = t
        e_out[j] = e


@jit
def _interp(values, grid_v, n, v):
    """V(v) linear between a boundary's grid speeds (sorted, the last the limit); INF above the
    top or next to an infeasible node."""
    if v > grid_v[n - 1] + 1e-9:
        return INF
    i = np.searchsorted(grid_v[:n], v) - 1
    if i < 0:
        i = 0
    if i > n - 2:
        i = n - 2
    lo = grid_v[i]
    f = (v - lo) / (grid_v[i + 1] - lo)
    a = values[i]
    b = values[i + 1]
    if f <= 1e-9:
        return a
    if f >= 1.0 - 1e-9:
        return b
    if a >= INF or b >= INF:
        return INF
    return a + f * (b - a)


@jit
def _backward(grid_v, grid_n, st_l, v_l, t_l, e_l, ok_f, t_f, e_f, lam, value):
    """V_k(j) = min over the control levels of E + lambda T + V_{k+1}(end speed), V_{k+1}
    interpolated in speed; V_{n-1} the exact stop's cost."""
    n_seg = grid_n.shape[0] - 1
    value[:, :] = INF
    k = n_seg - 1
    for j in range(grid_n[k]):
        if ok_f[j]:
            value[k, j] = e_f[j] + lam * t_f[j]
    for k in range(n_seg - 2, -1, -1):
        for j in range(0 if k == 0 else 1, grid_n[k]):
            best = INF
            for c in range(st_l.shape[2]):
                if st_l[k, j, c] != REACHED:
                    continue
                nxt = _interp(value[k + 1], grid_v[k + 1], grid_n[k + 1], v_l[k, j, c])
                if nxt >= INF:
                    continue
                cost = e_l[k, j, c] + lam * t_l[k, j, c] + nxt
                if cost < best:
                    best = cost
            value[k, j] = best


@jit
def _cost(tp, knots, pieces, nodes, node_piece, i0, i1, v0, u, eta, lam, value_next, grid_next, n_next):
    st, _, v, t, e = _segment(tp, knots, pieces, nodes, node_piece, i0, i1, nodes[i0], v0, u, eta, False)
    if st != REACHED:
        return INF, v, t, e
    nxt = _interp(value_next, grid_next, n_next, v)
    if nxt >= INF:
        return INF, v, t, e
    return e + lam * t + nxt, v, t, e


@jit
def _forward(tp, knots, pieces, nodes, node_piece, offsets, grid_v, grid_n, controls, eta, lam_a, value_a,
             lam_b, value_b, k_switch, v0, u_out, v_out, t_out, e_out):
    """The policy from the exact start, at the real (off-grid) speeds: on each segment the u in
    [-1, 1] minimising E + lambda T + V_{k+1} (V interpolated in speed; the best control level,
    then golden-section search between its neighbours), ``lam_a``, ``value_a`` before segment
    ``k_switch``, ``lam_b``, ``value_b`` from it on; then the last segment's exact stop. Fills the
    per-boundary speed, time and energy; returns ok."""
    n_seg = offsets.shape[0] - 1
    nc = controls.shape[0]
    g = 0.5 * (math.sqrt(5.0) - 1.0)
    v = v0
    v_out[0] = v0
    t_out[0] = 0.0
    e_out[0] = 0.0
    for k in range(n_seg - 1):
        i0 = offsets[k]
        i1 = offsets[k + 1] - 1
        lam = lam_a if k < k_switch else lam_b
        value = value_a[k + 1] if k < k_switch else value_b[k + 1]
        row = grid_v[k + 1]
        n_next = grid_n[k + 1]
        best = INF
        best_c = -1
        for c in range(nc):
            cost, _, _, _ = _cost(tp, knots, pieces, nodes, node_piece, i0, i1, v, controls[c], eta, lam, value,
                                  row, n_next)
            if cost < best:
                best, best_c = cost, c
        if best_c < 0:
            return False
        best_u = controls[best_c]
        # golden section on [u_{c-1}, u_{c+1}] (the cost is taken as unimodal there)
        a = controls[best_c - 1] if best_c > 0 else controls[0]
        b = controls[best_c + 1] if best_c + 1 < nc else controls[nc - 1]
        x1 = b - g * (b - a)
        x2 = a + g * (b - a)
        f1, _, _, _ = _cost(tp, knots, pieces, nodes, node_piece, i0, i1, v, x1, eta, lam, value, row, n_next)
        f2, _, _, _ = _cost(tp, knots, pieces, nodes, node_piece, i0, i1, v, x2, eta, lam, value, row, n_next)
        for _ in range(GOLDEN_ITERATIONS):
            if f1 < f2:
                b, x2, f2 = x2, x1, f1
                x1 = b - g * (b - a)
                f1, _, _, _ = _cost(tp, knots, pieces, nodes, node_piece, i0, i1, v, x1, eta, lam, value, row, n_next)
            else:
                a, x1, f1 = x1, x2, f2
                x2 = a + g * (b - a)
                f2, _, _, _ = _cost(tp, knots, pieces, nodes, node_piece, i0, i1, v, x2, eta, lam, value, row, n_next)
        if f1 < best:
            best, best_u = f1, x1
        if f2 < best:
            best, best_u = f2, x2
        _, v_end, t, e = _cost(tp, knots, pieces, nodes, node_piece, i0, i1, v, best_u, eta, lam, value, row, n_next)
        u_out[k] = best_u
        v = v_end
        v_out[k + 1] = v
        t_out[k + 1] = t_out[k] + t
        e_out[k + 1] = e_out[k] + e
    k = n_seg - 1
    ok, u, t, e = _final_stop(tp, knots, pieces, nodes, node_piece, offsets[k], offsets[k + 1] - 1, v, eta)
    if not ok:
        return False
    u_out[k] = u
    v_out[k + 1] = 0.0
    t_out[k + 1] = t_out[k] + t
    e_out[k + 1] = e_out[k] + e
    return True


@jit
def _simulate(tp, knots, pieces, nodes, node_piece, offsets, u, v0, eta, v_out, t_out, e_out):
    """A fixed segment command from v0, stopping wherever the train comes to a stand (the limit
    not enforced: the engine does not enforce it either). Fills the
    per-boundary speed, time and energy (up to the segment it stopped in); returns (status,
    segment index, final position, time, energy)."""
    n_seg = offsets.shape[0] - 1
    v = v0
    t = 0.0
    e = 0.0
    s = nodes[offsets[0]]
    v_out[0] = v
    for k in range(n_seg):
        st, s, v, dt, de = _segment(tp, knots, pieces, nodes, node_piece, offsets[k], offsets[k + 1] - 1,
                                    nodes[offsets[k]], v, u[k], eta, True, False)
        t += dt
        e += de
        v_out[k + 1] = v
        t_out[k + 1] = t
        e_out[k + 1] = e
        if st != REACHED:
            return st, k, s, t, e
    return REACHED, n_seg - 1, s, t, e


# -- the DP under the driveability rule ---------------------------------------------------------
# The state at boundary k also carries the kind q (POWER, HOLD, COAST, BRAKE: drive_rule) of the
# segment before it and how many segments c + 1 of that kind end there (c < n_count - 1; the last
# index stands for n_count or more). A change of kind costs mu and is allowed only after a phase
# certainly no shorter than min_phase_s: c + 1 >= cmin[k] (segment_phase_minimum).
@jit
def _interp_at(values, i, f):
    """:func:`_interp` with its cell ``i`` and fraction ``f`` known (``i < 0``: INF)."""
    if i < 0:
        return INF
    a = values[i]
    b = values[i + 1]
    if f <= 1e-9:
        return a
    if f >= 1.0 - 1e-9:
        return b
    if a >= INF or b >= INF:
        return INF
    return a + f * (b - a)


@jit
def _cells(grid_v, grid_n, st_l, v_l, ix_out, fr_out):
    """Each transition's cell and fraction in the next boundary's speed grid (-1: not reached,
    or above the top): what :func:`_interp` would find, found once for every lambda and mu."""
    n_seg = grid_n.shape[0] - 1
    for k in range(n_seg - 1):
        row = grid_v[k + 1]
        n = grid_n[k + 1]
        for j in range(grid_n[k]):
            for c in range(st_l.shape[2]):
                ix_out[k, j, c] = -1
                fr_out[k, j, c] = 0.0
                if st_l[k, j, c] != REACHED:
                    continue
                v = v_l[k, j, c]
                if v > row[n - 1] + 1e-9:
                    continue
                i = np.searchsorted(row[:n], v) - 1
                if i < 0:
                    i = 0
                if i > n - 2:
                    i = n - 2
                ix_out[k, j, c] = i
                fr_out[k, j, c] = (v - row[i]) / (row[i + 1] - row[i])


@jit
def _backward_rule(grid_n, ix_l, fr_l, t_l, e_l, kind_c, ok_f, t_f, e_f, kind_f, cmin, min_phase_s, lam, mu, value):
    """V_k(q, c, j) = min over the control levels allowed from (q, c) of E + lambda T (+ mu on a
    change of kind) + V_{k+1}(next state, end speed); V_{n-1} the exact stop's cost (a change into
    it allowed after a long phase, a last phase of coasting or power only if long itself: the
    final stop, braking, is exempt). ``value[0, 0, 0, 0]`` is the start's (no phase before it)."""
    n_seg = grid_n.shape[0] - 1
    nq = value.shape[1]
    n_cnt = value.shape[2]
    nc = kind_c.shape[0]
    value[:, :, :, :] = INF
    k = n_seg - 1
    for j in range(0 if k == 0 else 1, grid_n[k]):
        if not ok_f[j]:
            continue
        base = e_f[j] + lam * t_f[j]
        qf = kind_f[j]
        for q in range(nq):
            for c in range(n_cnt):
                if qf == q:
                    if qf == 3 or c + 2 >= cmin[k + 1]:
                        value[k, q, c, j] = base
                elif c + 1 >= cmin[k] and (qf == 3 or t_f[j] >= min_phase_s):
                    value[k, q, c, j] = base + mu
    best = np.empty((nq, n_cnt))
    for k in range(n_seg - 2, -1, -1):
        for j in range(0 if k == 0 else 1, grid_n[k]):
            best[:, :] = INF
            start_best = INF
            for ctl in range(nc):
                i = ix_l[k, j, ctl]
                if i < 0:
                    continue
                f = fr_l[k, j, ctl]
                base = e_l[k, j, ctl] + lam * t_l[k, j, ctl]
                qn = kind_c[ctl]
                nxt = value[k + 1, qn]
                enter = _interp_at(nxt[0], i, f)
                if k == 0:
                    if enter < INF and base + enter < start_best:
                        start_best = base + enter
                    continue
                for c in range(n_cnt):
                    cn = c + 1 if c + 1 < n_cnt else n_cnt - 1
                    stay = _interp_at(nxt[cn], i, f)
                    if stay < INF and base + stay < best[qn, c]:
                        best[qn, c] = base + stay
                if enter < INF:
                    cost = base + mu + enter
                    c0 = cmin[k] - 1
                    if c0 < 0:
                        c0 = 0
                    for q in range(nq):
                        if q == qn:
                            continue
                        for c in range(c0, n_cnt):
                            if cost < best[q, c]:
                                best[q, c] = cost
            if k == 0:
                value[0, 0, 0, 0] = start_best
            else:
                for q in range(nq):
                    for c in range(n_cnt):
                        value[k, q, c, j] = best[q, c]


@jit
def _forward_rule(tp, knots, pieces, nodes, node_piece, offsets, grid_v, grid_n, controls, kind_c, bands, cmin, eta,
                  mu, lam_a, value_a, lam_b, value_b, k_switch, v0, u_out, v_out, t_out, e_out):
    """:func:`_forward` under the rule: the state (kind, count) followed from the start; on each
    segment the control levels the state allows, the best one, then golden section between its
    neighbours *inside its kind's band* (``bands``), so the run keeps the kinds the DP chose."""
    n_seg = offsets.shape[0] - 1
    nc = controls.shape[0]
    n_cnt = value_a.shape[2]
    g = 0.5 * (math.sqrt(5.0) - 1.0)
    v = v0
    v_out[0] = v0
    t_out[0] = 0.0
    e_out[0] = 0.0
    q = 0
    c = 0
    for k in range(n_seg - 1):
        i0 = offsets[k]
        i1 = offsets[k + 1] - 1
        lam = lam_a if k < k_switch else lam_b
        value = value_a if k < k_switch else value_b
        row = grid_v[k + 1]
        n_next = grid_n[k + 1]
        best = INF
        best_c = -1
        best_cn = 0
        best_extra = 0.0
        for ctl in range(nc):
            qn = kind_c[ctl]
            if k == 0:
                cn = 0
                extra = 0.0
            elif qn == q:
                cn = c + 1 if c + 1 < n_cnt else n_cnt - 1
                extra = 0.0
            elif c + 1 >= cmin[k]:
                cn = 0
                extra = mu
            else:
                continue
            cost, _, _, _ = _cost(tp, knots, pieces, nodes, node_piece, i0, i1, v, controls[ctl], eta, lam,
                                  value[k + 1, qn, cn], row, n_next)
            if cost + extra < best:
                best, best_c, best_cn, best_extra = cost + extra, ctl, cn, extra
        if best_c < 0:
            return False
        qn = kind_c[best_c]
        nxt = value[k + 1, qn, best_cn]
        best_u = controls[best_c]
        lo_band = bands[qn, 0]
        hi_band = bands[qn, 1]
        a = controls[best_c - 1] if best_c > 0 else controls[0]
        b = controls[best_c + 1] if best_c + 1 < nc else controls[nc - 1]
        a = max(a, lo_band)
        b = min(b, hi_band)
        if b > a:
            x1 = b - g * (b - a)
            x2 = a + g * (b - a)
            f1, _, _, _ = _cost(tp, knots, pieces, nodes, node_piece, i0, i1, v, x1, eta, lam, nxt, row, n_next)
            f2, _, _, _ = _cost(tp, knots, pieces, nodes, node_piece, i0, i1, v, x2, eta, lam, nxt, row, n_next)
            for _ in range(GOLDEN_ITERATIONS):
                if f1 < f2:
                    b, x2, f2 = x2, x1, f1
                    x1 = b - g * (b - a)
                    f1, _, _, _ = _cost(tp, knots, pieces, nodes, node_piece, i0, i1, v, x1, eta, lam, nxt, row,
                                        n_next)
                else:
                    a, x1, f1 = x1, x2, f2
                    x2 = a + g * (b - a)
                    f2, _, _, _ = _cost(tp, knots, pieces, nodes, node_piece, i0, i1, v, x2, eta, lam, nxt, row,
                                        n_next)
            if f1 + best_extra < best:
                best, best_u = f1 + best_extra, x1
            if f2 + best_extra < best:
                best, best_u = f2 + best_extra, x2
        _, v_end, t, e = _cost(tp, knots, pieces, nodes, node_piece, i0, i1, v, best_u, eta, lam, nxt, row, n_next)
        u_out[k] = best_u
        q, c = qn, best_cn
        v = v_end
        v_out[k + 1] = v
        t_out[k + 1] = t_out[k] + t
        e_out[k + 1] = e_out[k] + e
    k = n_seg - 1
    ok, u, t, e = _final_stop(tp, knots, pieces, nodes, node_piece, offsets[k], offsets[k + 1] - 1, v, eta)
    if not ok:
        return False
    u_out[k] = u
    v_out[k + 1] = 0.0
    t_out[k + 1] = t_out[k] + t
    e_out[k + 1] = e_out[k] + e
    return True


# -- the problem, from plain data ---------------------------------------------------------------
@dataclass(frozen=True)
class GridSettings:
    """The DP's discretisation: speed grid step, control levels over [-1, 1], uniform position
    sub-steps per segment (the track's breakpoints add more)."""

    speed_step_mps: float = 0.5
    n_controls: int = 21
    substeps: int = 2

    def coarser(self) -> GridSettings:
        """Every resolution halved (speed step doubled, half the control intervals and sub-steps):
        the grid the error estimate compares with."""
        return GridSettings(2.0 * self.speed_step_mps, (self.n_controls - 1) // 2 + 1, max(1, self.substeps // 2))


GRIDS = {"coarse": GridSettings(1.0, 11, 1), "medium": GridSettings(0.5, 21, 2),
         "fine": GridSettings(0.25, 41, 4)}    # each is the next one's coarser()


@dataclass(frozen=True)
class ReferenceProblem:
    """The plan's problem as plain data: from a stop-or-moving start at ``bounds_m[0]`` to a stop
    at ``bounds_m[-1]`` in ``running_time_s``, one command per segment ``[bounds_m[k],
    bounds_m[k+1])``."""

    line: Line
    train: Train
    wind: WindProfile | None
    bounds_m: np.ndarray
    running_time_s: float
    start_speed_mps: float = 0.0
    start_time_s: float = 0.0

    @staticmethod
    def of(problem) -> ReferenceProblem:
        """From a :class:`~train_advisory.planning.problem.JourneyProblem` (read by its attributes:
        the reference imports nothing that reaches the engine)."""
        if getattr(problem, "timing_points", ()):
            raise ValueError("the reference handles no intermediate timing points")
        sim = problem.sim
        return ReferenceProblem(sim.line, sim.train, sim.wind, np.asarray(problem.segment_bounds_m(), dtype=float),
                                float(problem.running_time_s), float(problem.start_speed_mps),
                                float(problem.start_time_s))


@dataclass
class Discretised:
    """A problem on one grid of sub-steps: the train vector, the track pieces, the nodes."""

    tp: np.ndarray
    knots: np.ndarray
    pieces: np.ndarray
    nodes: np.ndarray          # every segment's sub-step ends, segment after segment
    node_piece: np.ndarray     # the piece of the sub-step starting at each node
    offsets: np.ndarray        # segment k's nodes are nodes[offsets[k] : offsets[k+1]]
    eta: float                 # largest step as a fraction of w / |a| (0.5 / substeps)

    @staticmethod
    def build(rp: ReferenceProblem, substeps: int, pieces: tuple[np.ndarray, np.ndarray] | None = None) -> Discretised:
        knots, table = pieces if pieces is not None else track_pieces(rp.line, rp.train, rp.wind)
        all_nodes, offsets = [], [0]
        b = rp.bounds_m
        for k in range(len(b) - 1):
            uniform = np.linspace(b[k], b[k + 1], substeps + 1)
            inner = knots[(knots > b[k] + MERGE_M) & (knots < b[k + 1] - MERGE_M)]
            nk = np.unique(np.concatenate([uniform, inner]))
            nk = nk[np.concatenate([[True], np.diff(nk) > MERGE_M])]
            nk[-1] = b[k + 1]
            all_nodes.append(nk)
            offsets.append(offsets[-1] + len(nk))
        nodes = np.concatenate(all_nodes)
        mids = 0.5 * (nodes[:-1] + nodes[1:])
        node_piece = np.append(np.searchsorted(knots, mids, side="right"), 0).astype(np.int64)
        return Discretised(train_vector(rp.train, rp.line.direction), knots, table, nodes, node_piece,
                           np.array(offsets, dtype=np.int64),
                           0.5 / substeps)

    @property
    def n_segments(self) -> int:
        return len(self.offsets) - 1

    def boundary_limit_mps(self, rp: ReferenceProblem) -> np.ndarray:
        """The highest speed allowed at each boundary (the limits of the pieces on both sides)."""
        b = rp.bounds_m
        right = self.pieces[np.searchsorted(self.knots, b, side="right"), P_LIMIT]
        left = self.pieces[np.searchsorted(self.knots, b, side="left"), P_LIMIT]
        return np.minimum(left, right)


@dataclass(frozen=True)
class CommandRun:
    """A fixed command through the reference's own integrator."""

    status: str                 # reached, stopped, overspeed or stalled
    final_position_m: float
    running_time_s: float
    energy_j: float
    speed_mps: np.ndarray       # at each boundary reached
    time_s: np.ndarray
    energy_at_j: np.ndarray


STATUS = ("reached", "stopped", "overspeed", "stalled")


def simulate_command(rp: ReferenceProblem, u: np.ndarray, substeps: int = 4) -> CommandRun:
    """Run a segment command (one ``u`` per segment of ``rp``) with the reference's integrator,
    from the start until the train stops (or reaches the last boundary)."""
    d = Discretised.build(rp, substeps)
    u = np.clip(np.asarray(u, dtype=float), -1.0, 1.0)
    if len(u) != d.n_segments:
        raise ValueError(f"{len(u)} commands for {d.n_segments} segments")
    n = d.n_segments + 1
    v_at, t_at, e_at = np.zeros(n), np.zeros(n), np.zeros(n)
    st, k, s, t, e = _simulate(d.tp, d.knots, d.pieces, d.nodes, d.node_piece, d.offsets, u, rp.start_speed_mps,
                               d.eta, v_at, t_at, e_at)
    return CommandRun(STATUS[st], float(s), float(t), float(e), v_at[:k + 2], t_at[:k + 2], e_at[:k + 2])


@dataclass(frozen=True)
class ReferenceSolution:
    """The DP's answer: per-segment command; speed, time and net energy at each boundary, as its
    own integrator gives them; its time price. Under a driveability rule (``rule`` not None) also
    its price per change of kind ``change_price_j`` (mu) and the rule's verdict on its run."""

    u: np.ndarray
    bounds_m: np.ndarray
    speed_mps: np.ndarray
    time_s: np.ndarray
    energy_j: float
    running_time_s: float
    time_multiplier_j_per_s: float
    grid: GridSettings
    iterations: int
    scheduled_running_time_s: float
    wall_s: float = 0.0
    rule: DriveabilityRule | None = None
    change_price_j: float = 0.0
    min_phase_segments: int = 1     # the longest run of segments the rule state had to count

    @property
    def energy_at_schedule_j(self) -> float:
        """The energy corrected to the exact scheduled running time to first order: the multiplier
        is -dE/dT at the optimum, so E(T_s) ~ E(T) + lambda (T - T_s)."""
        return self.energy_j + self.time_multiplier_j_per_s * (self.running_time_s - self.scheduled_running_time_s)

    @property
    def energy_kwh(self) -> float:
        """The schedule-corrected energy in kWh (the one the gap divides by)."""
        return self.energy_at_schedule_j / J_PER_KWH

    def driveability(self, rule: DriveabilityRule | None = None) -> RuleCheck:
        """The rule's verdict on this run (``rule``: its own by default, else the default rule)."""
        rule = rule or self.rule or DriveabilityRule()
        return check_rule(self.u, self.time_s, rule)

    @property
    def lagrangian_bound_j(self) -> float | None:
        """Under a rule: a lower bound, on this grid and within the DP's class of runs (phases
        certainly no shorter than ``min_phase_s``), of the least energy of a run meeting the
        schedule with at most the rule's changes of kind: the run minimises ``E + lambda T + mu N``,
        so a run with ``N' <= N_max`` changes in ``T_s`` uses at least ``E(T_s) - mu (N_max - N)``
        (weak duality). None without a rule."""
        if self.rule is None:
            return None
        n_max = self.rule.max_changes_per_min * self.running_time_s / 60.0
        return self.energy_at_schedule_j - self.change_price_j * max(n_max - self.driveability().n_changes, 0.0)


@dataclass(frozen=True)
class ReferenceWithError:
    """A solution and the same problem on the next two coarser grids. The error estimate of the
    solution is its last refinement step, or half the step before it if that is larger (the error
    taken to fall at least linearly with the grid: one step alone can be small by chance)."""

    solution: ReferenceSolution
    coarser: ReferenceSolution
    coarsest: ReferenceSolution | None = None     # None: no feasible run on that grid
    error_j: float = field(init=False)

    def __post_init__(self):
        e = [r.energy_at_schedule_j for r in (self.solution, self.coarser, self.coarsest) if r is not None]
        steps = np.abs(np.diff(e))
        error = float(steps[0]) if len(steps) < 2 else float(max(steps[0], 0.5 * steps[1]))
        object.__setattr__(self, "error_j", error)


def _grid(rp: ReferenceProblem, d: Discretised, dv: float) -> tuple[np.ndarray, np.ndarray]:
    """Per boundary: the grid speeds 0, dv, ... and, as the last node, the highest feasible speed
    there (the limit, or lower where a braking curve to a lower limit or to the stop bounds it);
    the first boundary holds the start speed only."""
    limit = d.boundary_limit_mps(rp)
    limit = np.where(np.isfinite(limit), limit, NO_LIMIT_MPS)
    top = np.zeros(len(limit))
    _feasible_tops(d.tp, d.knots, d.pieces, d.nodes, d.node_piece, d.offsets, limit, d.eta, top)
    n = (np.floor(top / dv - 1e-9) + 2).astype(np.int64)
    n[top <= 0.0] = 1
    grid = np.zeros((len(top), int(n.max())))
    for k, x in enumerate(top):
        grid[k, :n[k] - 1] = np.arange(n[k] - 1) * dv
        grid[k, n[k] - 1] = x
    grid[0, :] = 0.0
    grid[0, 0], n[0] = rp.start_speed_mps, 1
    return grid, n


@dataclass
class _Tables:
    """The DP on one grid: every transition from every grid speed under every control level,
    and the exact stop from every grid speed of the last segment's start."""

    d: Discretised
    grid_v: np.ndarray
    grid_n: np.ndarray
    controls: np.ndarray
    levels: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]   # status, end speed, time, energy
    final: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]    # ok, u, time, energy
    start_speed_mps: float
    cells: tuple[np.ndarray, np.ndarray] | None = None              # each transition's grid cell (the rule DP)

    @staticmethod
    def build(rp: ReferenceProblem, grid: GridSettings) -> _Tables:
        d = Discretised.build(rp, grid.substeps)
        grid_v, grid_n = _grid(rp, d, float(grid.speed_step_mps))
        controls = np.linspace(-1.0, 1.0, grid.n_controls)
        shape = (d.n_segments, grid_v.shape[1], len(controls))
        st_l = np.full(shape, STALLED, dtype=np.int8)
        v_l, t_l, e_l = np.zeros(shape, np.float32), np.zeros(shape, np.float32), np.zeros(shape, np.float32)
        _levels(d.tp, d.knots, d.pieces, d.nodes, d.node_piece, d.offsets, grid_v, grid_n, controls, d.eta, st_l, v_l,
                t_l, e_l)
        m = grid_v.shape[1]
        final = (np.zeros(m, dtype=np.bool_), np.zeros(m), np.zeros(m), np.zeros(m))
        _final_transitions(d.tp, d.knots, d.pieces, d.nodes, d.node_piece, d.offsets, grid_v, grid_n, d.eta, *final)
        return _Tables(d, grid_v, grid_n, controls, (st_l, v_l, t_l, e_l), final, rp.start_speed_mps)

    def values(self, lam: float) -> np.ndarray:
        value = np.zeros((self.d.n_segments, self.grid_v.shape[1]))
        ok_f, _, t_f, e_f = self.final
        _backward(self.grid_v, self.grid_n, *self.levels, ok_f, t_f, e_f, lam, value)
        return value

    def forward(self, lam_a: float, value_a: np.ndarray, lam_b: float = 0.0, value_b: np.ndarray | None = None,
                k_switch: int | None = None):
        """The run at the real speeds (:func:`_forward`): (ok, u, speed, time, energy per boundary)."""
        n = self.d.n_segments
        u, v_at, t_at, e_at = np.zeros(n), np.zeros(n + 1), np.zeros(n + 1), np.zeros(n + 1)
        d = self.d
        ok = _forward(d.tp, d.knots, d.pieces, d.nodes, d.node_piece, d.offsets, self.grid_v, self.grid_n,
                      self.controls, d.eta, lam_a, value_a, lam_b, value_a if value_b is None else value_b,
                      n if k_switch is None else k_switch, self.start_speed_mps, u, v_at, t_at, e_at)
        return ok, (u, v_at, t_at, e_at)


class _RuleTables:
    """The DP under a driveability rule on the transitions of a :class:`_Tables` (they do not
    depend on the kind): the kind of each control level and of each exact stop, each transition's
    cell in the next speed grid, and the phase minimum (:func:`phase_minimum_segments`)."""

    def __init__(self, rp: ReferenceProblem, tables: _Tables, rule: DriveabilityRule):
        self.tables, self.rule = tables, rule
        st_l, v_l, _, _ = tables.levels
        ix = np.full(st_l.shape, -1, dtype=np.int32)
        fr = np.zeros(st_l.shape, dtype=np.float32)
        _cells(tables.grid_v, tables.grid_n, st_l, v_l, ix, fr)
        self.ix, self.fr = ix, fr
        self.kind_c = kinds_of(tables.controls).astype(np.int64)
        self.kind_f = kinds_of(tables.final[1]).astype(np.int64)
        self.bands = kind_bands()
        self.cmin = phase_minimum_segments(rp, tables.d, rule.min_phase_s)
        finite = self.cmin[self.cmin < UNREACHABLE]
        self.n_count = int(max(finite.max() if len(finite) else 1, 1))

    def values(self, lam: float, mu: float) -> np.ndarray:
        t = self.tables
        value = np.zeros((t.d.n_segments, 4, self.n_count, t.grid_v.shape[1]))
        ok_f, _, t_f, e_f = t.final
        _, _, t_l, e_l = t.levels
        _backward_rule(t.grid_n, self.ix, self.fr, t_l, e_l, self.kind_c, ok_f, t_f, e_f, self.kind_f, self.cmin,
                       float(self.rule.min_phase_s), lam, mu, value)
        return value

    def forward(self, mu: float, lam_a: float, value_a: np.ndarray, lam_b: float = 0.0,
                value_b: np.ndarray | None = None, k_switch: int | None = None):
        t, d = self.tables, self.tables.d
        n = d.n_segments
        u, v_at, t_at, e_at = np.zeros(n), np.zeros(n + 1), np.zeros(n + 1), np.zeros(n + 1)
        ok = _forward_rule(d.tp, d.knots, d.pieces, d.nodes, d.node_piece, d.offsets, t.grid_v, t.grid_n, t.controls,
                           self.kind_c, self.bands, self.cmin, d.eta, mu, lam_a, value_a, lam_b,
                           value_a if value_b is None else value_b, n if k_switch is None else k_switch,
                           t.start_speed_mps, u, v_at, t_at, e_at)
        return ok, (u, v_at, t_at, e_at)


UNREACHABLE = 1 << 30     # a phase minimum no count reaches: no change of kind there
PHASE_SPEED_MARGIN = 1e-3  # the speed bound of a segment raised by this share (a sub-step's speed may peak inside it)


def phase_minimum_segments(rp: ReferenceProblem, d: Discretised, min_phase_s: float) -> np.ndarray:
    """Per boundary ``k``, the fewest segments ``c`` ending there that take at least
    ``min_phase_s`` on *any* run of the DP: each segment takes at least its length over the highest
    limit on it (a run is never over the limit at a sub-step end), so a phase of ``c`` segments
    whose such times add up to ``min_phase_s`` is certainly not short. ``UNREACHABLE`` where even
    every segment from the start does not add up."""
    n = d.n_segments
    v_max = np.zeros(n)
    for k in range(n):
        lim = d.pieces[d.node_piece[d.offsets[k]:d.offsets[k + 1] - 1], P_LIMIT]
        lim = np.where(np.isfinite(lim), lim, NO_LIMIT_MPS)
        v_max[k] = max(float(lim.max()) if len(lim) else NO_LIMIT_MPS, rp.start_speed_mps if k == 0 else 0.0)
    t_min = np.diff(rp.bounds_m) / (v_max * (1.0 + PHASE_SPEED_MARGIN))
    cum = np.concatenate([[0.0], np.cumsum(t_min)])
    cmin = np.full(n + 1, UNREACHABLE, dtype=np.int64)
    for k in range(1, n + 1):
        # the fewest c with cum[k] - cum[k - c] >= min_phase_s
        need = cum[k] - min_phase_s
        if need < -1e-12:
            continue
        c = k - int(np.searchsorted(cum[:k + 1], need, side="right") - 1)
        cmin[k] = max(c, 1)
    return cmin


def _lambda_search(solve, target: float, time_tolerance_s: float, max_iterations: int, lam0: float | None):
    """The time price meeting ``target`` from below: ``solve(lam) -> (in_time, ok, run, value)``.
    Bracketed from ``lam0`` (a guess: steps of 25 %) or from 1e5 J/s up (steps of 4x), then
    bisected until the run is within ``time_tolerance_s`` of the target. Returns the fastest run in
    time (lam, run, value), the slowest late one found (or None) and the iterations."""
    if lam0 is None:
        lo, hi = 0.0, 1e5
        in_time, ok, run, value = solve(hi)
        while ok and not in_time and hi < 1e11:
            lo, hi = hi, hi * 4.0
            in_time, ok, run, value = solve(hi)
        slow = None
    else:
        in_time, ok, run, value = solve(lam0)
        slow = None
        if in_time:
            hi, fast = lam0, (lam0, run, value)
            lo = lam0 / 1.25
            while True:
                in_lo, ok_lo, run_lo, value_lo = solve(lo)
                if not in_lo:
                    if ok_lo:
                        slow = (lo, run_lo, value_lo)
                    break
                hi, fast = lo, (lo, run_lo, value_lo)
                if lo < 1.0:
                    lo = 0.0
                    break
                lo /= 1.25
            in_time, ok, run, value = True, True, fast[1], fast[2]
        else:
            lo, hi = lam0, lam0 * 1.25
            if ok:
                slow = (lam0, run, value)
            in_time, ok, run, value = solve(hi)
            while ok and not in_time and hi < 1e11:
                lo, hi = hi, hi * 1.25
                if ok:
                    slow = (lo, run, value)
                in_time, ok, run, value = solve(hi)
    if not ok:
        raise ValueError("the reference DP found no feasible run (grid too coarse or the request impossible)")
    if not in_time:
        raise ValueError(f"the reference DP cannot run in {target:.1f} s (fastest on its grid: {run[2][-1]:.1f} s)")
    fast = (hi, run, value)
    iterations = 0
    while iterations < max_iterations and target - fast[1][2][-1] > time_tolerance_s and hi - lo > 1e-9 * hi:
        iterations += 1
        lam = 0.5 * (lo + hi)
        in_time, ok, run, value = solve(lam)
        if in_time:
            hi, fast = lam, (lam, run, value)
        else:
            lo = lam
            if ok:
                slow = (lam, run, value)
    return fast, slow, iterations


def _mixed(forward, fast, slow, target: float, accept=lambda run: True):
    """Where ``T(lambda)`` jumps (the grid is discrete): the fast policy up to segment k and the
    slow one after it, k bisected, is another run of the integrator, closer to the schedule."""
    run = fast[1]
    k_lo, k_hi = 0, len(run[0])
    while k_hi - k_lo > 1:
        k = (k_lo + k_hi) // 2
        ok, mixed = forward(fast[0], fast[2], slow[0], slow[2], k)
        if ok and mixed[2][-1] <= target:
            k_hi = k
            if mixed[2][-1] > run[2][-1] and accept(mixed):
                run = mixed
        else:
            k_lo = k
    return run


def solve_reference(problem, grid: GridSettings = GRIDS["medium"], *, rule: DriveabilityRule | None = None,
                    hint: ReferenceSolution | None = None, time_tolerance_s: float = 0.05,
                    max_iterations: int = 60) -> ReferenceSolution:
    """The DP optimum of ``problem`` (a :class:`ReferenceProblem`, or a ``JourneyProblem``) meeting
    its running time from below (within ``time_tolerance_s``, else the closest run not later).
    With a ``rule``, the optimum under it (:func:`_solve_under_rule`; ``hint``, a solution on a
    coarser grid, starts its searches)."""
    t_wall = time.perf_counter()
    rp = problem if isinstance(problem, ReferenceProblem) else ReferenceProblem.of(problem)
    return _solve_on(rp, _Tables.build(rp, grid), grid, rule, hint, time_tolerance_s, max_iterations, t_wall)


def _solve_on(rp: ReferenceProblem, tables: _Tables, grid: GridSettings, rule: DriveabilityRule | None,
              hint: ReferenceSolution | None, time_tolerance_s: float, max_iterations: int,
              t_wall: float) -> ReferenceSolution:
    """:func:`solve_reference` on tables already built."""
    target = rp.running_time_s
    if rule is not None:
        return _solve_under_rule(rp, tables, grid, rule, hint, time_tolerance_s, max_iterations, t_wall)

    def solve(lam):
        value = tables.values(lam)
        ok, run = tables.forward(lam, value)
        return ok and run[2][-1] <= target, ok, run, value

    fast, slow, iterations = _lambda_search(solve, target, time_tolerance_s, max_iterations, None)
    lam, run, _ = fast
    if target - run[2][-1] > time_tolerance_s and slow is not None:
        run = _mixed(tables.forward, fast, slow, target)
    return _solution(rp, run, lam, grid, iterations, t_wall)


def _solution(rp: ReferenceProblem, run, lam: float, grid: GridSettings, iterations: int, t_wall: float,
              **rule_fields) -> ReferenceSolution:
    u, v_at, t_at, e_at = run
    return ReferenceSolution(u=u, bounds_m=rp.bounds_m.copy(), speed_mps=v_at, time_s=rp.start_time_s + t_at,
                             energy_j=float(e_at[-1]), running_time_s=float(t_at[-1]), time_multiplier_j_per_s=lam,
                             grid=grid, iterations=iterations, scheduled_running_time_s=rp.running_time_s,
                             wall_s=time.perf_counter() - t_wall, **rule_fields)


MU_START_J = 1e5            # the first price of a change of kind tried above 0 (then 4x steps)
MU_MAX_J = 1e11
MU_RATIO = 1.15             # the price is bisected (geometrically) until its bracket is this narrow
SEARCH_TOLERANCE_S = 0.5    # the time tolerance while the price is searched (the final run: the caller's)


def _solve_under_rule(rp: ReferenceProblem, tables: _Tables, grid: GridSettings, rule: DriveabilityRule,
                      hint: ReferenceSolution | None, time_tolerance_s: float, max_iterations: int,
                      t_wall: float) -> ReferenceSolution:
    """The least ``E + lambda T + mu N`` (``N`` changes of kind) over runs whose phases are all
    certainly no shorter than ``min_phase_s`` (the final stop exempt), ``lambda`` meeting the
    schedule, ``mu`` the smallest price (bisected) whose run has at most ``max_changes_per_min``
    changes a minute: the module docstring's *DP under the rule*."""
    rt = _RuleTables(rp, tables, rule)
    target = rp.running_time_s
    iterations = 0

    def meets(run) -> bool:
        return check_rule(run[0], run[2], rule).meets_rule

    def at_price(mu: float, lam0: float | None, tolerance_s: float):
        nonlocal iterations

        def solve(lam):
            value = rt.values(lam, mu)
            ok, run = rt.forward(mu, lam, value)
            return ok and run[2][-1] <= target, ok, run, value

        fast, slow, it = _lambda_search(solve, target, tolerance_s, max_iterations, lam0)
        iterations += it + 1
        run = fast[1]
        if target - run[2][-1] > tolerance_s and slow is not None:
            run = _mixed(lambda la, va, lb, vb, k: rt.forward(mu, la, va, lb, vb, k), fast, slow, target,
                         accept=meets if meets(run) else (lambda r: True))
        return fast[0], run

    lam_guess = hint.time_multiplier_j_per_s if hint is not None else None
    # no price at all first, at the final tolerance: the phase minimum alone may be enough
    lam, run = at_price(0.0, lam_guess, time_tolerance_s)
    if meets(run):
        return _solution(rp, run, lam, grid, iterations, t_wall, rule=rule, change_price_j=0.0,
                         min_phase_segments=rt.n_count)
    # bracket the price: lo breaks the rule (0 does), hi meets it; from the coarser grid's price
    lo, hi, best = 0.0, MU_START_J, None
    if hint is not None and hint.change_price_j > 0.0:
        hi = hint.change_price_j
        lam_h, run_h = at_price(hi, lam, SEARCH_TOLERANCE_S)
        if meets(run_h):
            best = (lam_h, run_h)
            while hi / 2.0 >= MU_START_J / 4.0:
                lam_lo, run_lo = at_price(hi / 2.0, best[0], SEARCH_TOLERANCE_S)
                if not meets(run_lo):
                    lo = hi / 2.0
                    break
                hi, best = hi / 2.0, (lam_lo, run_lo)
        else:
            lo, hi = hi, 2.0 * hi
    while best is None:
        lam_hi, run_hi = at_price(hi, lam, SEARCH_TOLERANCE_S)
        if meets(run_hi):
            best = (lam_hi, run_hi)
        elif hi >= MU_MAX_J:
            raise ValueError("the reference DP found no run meeting the driveability rule")
        else:
            lo, hi, lam = hi, hi * 4.0, lam_hi
    # bisected geometrically (from 0: down in steps of 4x to MU_START_J / 4)
    while (lo == 0.0 and hi / 4.0 >= MU_START_J / 4.0) or (lo > 0.0 and hi / lo > MU_RATIO):
        mu = math.sqrt(lo * hi) if lo > 0.0 else hi / 4.0
        lam_m, run_m = at_price(mu, best[0], SEARCH_TOLERANCE_S)
        if meets(run_m):
            hi, best = mu, (lam_m, run_m)
        else:
            lo = mu
    # the chosen price's run at the caller's tolerance (raised a little where that breaks the rule)
    mu = hi
    for _ in range(8):
        lam, run = at_price(mu, best[0], time_tolerance_s)
        if meets(run):
            break
        mu *= 1.1
    else:
        lam, run = best
        mu = hi
    return _solution(rp, run, lam, grid, iterations, t_wall, rule=rule, change_price_j=mu,
                     min_phase_segments=rt.n_count)


def solve_with_error(problem, grid: GridSettings = GRIDS["medium"], rule: DriveabilityRule | None = None
                     ) -> ReferenceWithError:
    """:func:`solve_reference` on ``grid`` and on the next two coarser grids (under ``rule`` if
    given: each grid its own prices, the coarser grid's answer starting the finer's searches): the
    answer with its error estimate by refinement (:class:`ReferenceWithError`)."""
    free, under_rule = _solve_grids(problem, grid, rule, free=rule is None)
    return free if rule is None else under_rule


def solve_references(problem, grid: GridSettings = GRIDS["medium"], rule: DriveabilityRule = DriveabilityRule()
                     ) -> tuple[ReferenceWithError, ReferenceWithError]:
    """The free reference and the one under ``rule``, each with its error estimate
    (:func:`solve_with_error`), on the same transition tables (built once per grid: they do not
    depend on the rule). A solution's ``wall_s`` is its own; the free one's includes the tables."""
    return _solve_grids(problem, grid, rule, free=True)


def _solve_grids(problem, grid: GridSettings, rule: DriveabilityRule | None, free: bool):
    """The free solutions (if ``free``) and those under ``rule`` (if given) on the three grids,
    coarsest first, one grid's tables at a time."""
    rp = problem if isinstance(problem, ReferenceProblem) else ReferenceProblem.of(problem)
    grids = (grid.coarser().coarser(), grid.coarser(), grid)
    free_runs: list[ReferenceSolution | None] = []
    rule_runs: list[ReferenceSolution | None] = []
    hint = None
    for i, g in enumerate(grids):
        t_wall = time.perf_counter()
        tables = _Tables.build(rp, g)
        for runs, r in ((free_runs, None), (rule_runs, rule)):
            if (r is None and not free) or (runs is rule_runs and rule is None):
                continue
            try:
                runs.append(_solve_on(rp, tables, g, r, hint if r is not None else None, 0.05, 60, t_wall))
            except ValueError:
                if i > 0:          # only the coarsest grid may find no run (None: ReferenceWithError)
                    raise
                runs.append(None)
            t_wall = time.perf_counter()
        if rule_runs and rule_runs[-1] is not None:
            hint = rule_runs[-1]
        del tables

    def with_error(runs):
        return ReferenceWithError(runs[2], runs[1], runs[0]) if runs else None

    return with_error(free_runs), with_error(rule_runs)

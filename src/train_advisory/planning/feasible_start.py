"""A first command that already meets punctuality: the optimiser's starting point.

The paper's perturbation method (§3.2) searches deviations around a command that arrives on
time, stopped, under the limit. This module builds one as a segment command: the timetable
driving's speed profile (the minimum-time ceiling capped at a cruise speed, see
:mod:`baseline`) is followed segment by segment — each segment's ``u`` is the largest (found by
bisection) that keeps the train under the profile over the segment, and the last segment's ``u``
the one that stops the train at the destination. The integration is the simulator's own (same RK4 steps, same
segment switching inside steps), so the full simulation reproduces it exactly. The cruise speed
is then adjusted by the secant method until the arrival is on time.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from train_advisory._jit import jit
from train_advisory.errors import InputError
from train_advisory.model.track_profile import cell_at, cell_end_m, load_cell, n_cells
from train_advisory.planning.minimum_time import speed_ceiling
from train_advisory.planning.problem import JourneyProblem, Residuals
from train_advisory.sim.kernel import (
    I_S,
    I_T,
    I_V,
    N_STATE,
    STEP_EVENT,
    STEP_STOPPED,
    ebrake_capacity_n,
    load_state,
    resistance_n,
    step,
    store_state,
)
from train_advisory.sim.simulator import Trajectory
from train_advisory.units import KMH_PER_MPS

START_MARGIN_MPS = 0.5 / KMH_PER_MPS  # the start command keeps this far under the ceiling


@jit
def _target_at(target, step_m, s):
    x = s / step_m
    n = target.shape[0]
    if x <= 0.0:
        return target[0]
    i = int(x)
    if i >= n - 1:
        return target[n - 1]
    return target[i] if target[i] < target[i + 1] else target[i + 1]


@jit
def _run_segment(p, fx, cells, target, step_m, u_k, seg_end, is_last, x0, dt, t_max, anchor):
    """Simulate from state ``x0`` with the command ``u_k`` held (the trial value of this segment,
    and of every later one) through the engine's event-aware steps.

    Non-last segment: returns the largest excess of the speed over the target at the step ends
    inside the segment and at its end (negative when under it everywhere), and writes the state
    at ``seg_end`` into ``anchor``. Last segment: returns the stop position minus ``seg_end``.
    """
    x = load_state(x0)
    i = cell_at(cells, x[I_S])
    excess = -1e9
    s_event = np.inf if is_last else seg_end
    while True:
        if x[I_T] >= t_max:
            if is_last:
                return 1e6
            store_state(x, anchor)
            return excess
        h = dt if x[I_T] + dt <= t_max else t_max - x[I_T]
        cell = load_cell(cells, i)
        kind, s_cell, _, _, x, _ = step(p, fx, cell, u_k, x, h, s_event, None)
        if s_cell + 1e-9 >= cell.end_m:     # the step left its cell: find the next (forward only)
            while i + 1 < n_cells(cells) and cell_end_m(cells, i) <= s_cell + 1e-9:
                i += 1
        if kind == STEP_STOPPED:
            if is_last:
                return x[I_S] - seg_end
            # stalled before the end of the segment: far under the target, never chosen
            return -1.0 - (seg_end - x[I_S]) / (seg_end - x0[I_S] + 1.0) if x[I_S] < seg_end else excess
        if not is_last and kind == STEP_EVENT:
            store_state(x, anchor)
            e = x[I_V] - _target_at(target, step_m, seg_end - 1e-6)
            return e if e > excess else excess
        if not is_last:
            e = x[I_V] - _target_at(target, step_m, x[I_S])
            if e > excess:
                excess = e


@jit
def follow_profile(p, fx, cells, target, step_m, seg0, seglen, k_first, n_seg, s0, v0, t0, dt, dest, t_max,
                   pulse_glide, v_pulse):
    """Segment commands u[k_first : k_first + n_seg]: on each segment the largest u that keeps the
    train under ``target``; on the last one the u that stops it at ``dest``.

    With ``pulse_glide`` a segment gets full traction if the train enters it under ``v_pulse``
    (a speed profile on the same grid as ``target``)
    and that stays under the target, else coasting if that stays under the target, and only then
    the largest braking command that does: the train alternates full power and coasting around
    ``v_pulse`` instead of holding a speed at part power, which is what an efficiency rising with
    power rewards (paper eq. 7 with a > 0)."""
    u = np.zeros(k_first + n_seg)
    x = np.zeros(N_STATE)
    x[I_S] = s0
    x[I_V] = v0
    x[I_T] = t0
    anchor = np.zeros(N_STATE)
    for kk in range(n_seg):
        k = k_first + kk
        is_last = kk == n_seg - 1
        seg_end = seg0 + (k + 1) * seglen
        if seg_end > dest or is_last:
            seg_end = dest
        lo = -1.0
        hi = 1.0
        need_search = is_last or (pulse_glide and x[I_V] >= _target_at(v_pulse, step_m, x[I_S])) or _run_segment(
            p, fx, cells, target, step_m, 1.0, seg_end, is_last, x, dt, t_max, anchor) > 0.0
        if need_search and pulse_glide and not is_last:
            if _run_segment(p, fx, cells, target, step_m, 0.0, seg_end, is_last, x, dt, t_max, anchor) <= 0.0:
                need_search = False
                lo = 0.0
            else:
                hi = 0.0
        elif not need_search:
            lo = 1.0
        if need_search:
            for _ in range(40):
                mid = 0.5 * (lo + hi)
                got = _run_segment(p, fx, cells, target, step_m, mid, seg_end, is_last, x, dt, t_max, anchor)
                if got > 0.0:
                    hi = mid
                else:
                    lo = mid
                if hi - lo < 1e-7:
                    break
        u[k] = lo
        if not is_last:
            _run_segment(p, fx, cells, target, step_m, lo, seg_end, is_last, x, dt, t_max, anchor)
            for j in range(N_STATE):
                x[j] = anchor[j]
    return u[k_first:]


@jit
def coast_brake_curve(p, fx, cells, step_m, n, i_start, i_dest, v_brake_mps):
    """Speed profile ending a journey by coasting, then braking on the electric brake alone.

    Integrated backwards from the stop at ``i_dest``: the regenerative braking curve up to
    ``v_brake_mps``, then the coasting curve (resistance and weight only). Where coasting would
    speed the train up backwards (a steep downhill) the curve is held, not lowered.
    """
    v = np.full(n, 1e9)
    for i in range(i_dest, n):
        v[i] = 0.0
    inertia = p.mass_kg * p.rotating_mass_factor
    braking = True
    for i in range(i_dest - 1, i_start - 1, -1):
        v_next = v[i + 1]
        s_next = (i + 1) * step_m
        cell = load_cell(cells, cell_at(cells, s_next))
        resist, weight = resistance_n(p, fx, cell, s_next, v_next)
        force = resist - weight
        if braking:
            e_cap = ebrake_capacity_n(p, v_next)
            if e_cap <= 0.0:
                e_cap = 0.5 * p.pneumatic_max_force_n
            if e_cap > cell.adhesion_force_n:     # a low-adhesion stretch
                e_cap = cell.adhesion_force_n
            force += e_cap
        decel = force / inertia
        if decel < 0.0:
            decel = 0.0
        v[i] = np.sqrt(v_next * v_next + 2.0 * decel * step_m)
        if braking and v[i] >= v_brake_mps:
            braking = False
        if v[i] > 200.0:
            for j in range(i_start, i):
                v[j] = 1e9
            break
    return v


@dataclass(frozen=True)
class FeasibleStart:
    u: np.ndarray
    cruise_speed_mps: float
    brake_speed_mps: float | None   # speed at which the final coast ends and braking starts
    trajectory: Trajectory
    residuals: Residuals
    candidates: int                 # profiles tried


# final braking speeds tried, as fractions of the cruise speed (1 = no final coast)
BRAKE_SPEED_FRACTIONS = (1.0, 0.97, 0.93, 0.88, 0.8, 0.7, 0.55)


def _secant(measure, aim, lo, hi, max_iterations, accept):
    """Find v in [lo, hi] with measure(v)[0] close to ``aim`` (measure decreasing in v), by the
    secant method safeguarded by bisection. measure(v) -> (time, payload). Returns the list of
    tries [(v, time, payload)]."""
    tried = [(hi, *measure(hi))]
    v = 0.5 * (lo + hi)
    for _ in range(max_iterations):
        if abs(tried[-1][1] - aim) < accept:
            break
        t_v, payload = measure(v)
        tried.append((v, t_v, payload))
        if t_v > aim:
            lo = v
        else:
            hi = v
        below = [(vv, tt) for vv, tt, _ in tried if tt <= aim]
        above = [(vv, tt) for vv, tt, _ in tried if aim < tt < np.inf]
        v_next = 0.5 * (lo + hi)
        if below and above:
            (v1, t1), (v2, t2) = max(below, key=lambda q: q[1]), min(above, key=lambda q: q[1])
            if t2 != t1:
                cand = v1 + (aim - t1) * (v2 - v1) / (t2 - t1)
                if lo < cand < hi:
                    v_next = cand
        v = v_next
    return tried


def feasible_start(problem: JourneyProblem, *, max_iterations: int = 12,
                   brake_fractions: tuple[float, ...] = BRAKE_SPEED_FRACTIONS) -> FeasibleStart:
    """A segment command meeting the problem's constraints, or an InputError saying why not.

    The profile is the timetable driving (the ceiling capped at a cruise speed), optionally
    ending with a coast and a regenerative brake; for each final braking speed the cruise speed
    is solved for the arrival time, and the lowest-energy feasible command is kept. Timing
    points that the plain profile would pass too early get a lower cap on the stretch before
    them, solved for a passing time just inside their window.
    """
    sim = problem.sim
    where = sim.line.source or sim.line.line_id
    ceiling = speed_ceiling(sim, problem.start_m, problem.destination_m)
    positions = sim.profile.position_m
    grid = np.interp(positions, ceiling.position_m, ceiling.speed_mps)
    grid = np.maximum(grid - START_MARGIN_MPS, 0.0)
    v_top = float(np.max(grid))
    t_max = problem.start_time_s + 3 * problem.running_time_s + 600.0
    i_start = max(int(problem.start_m / sim.profile.step_m), 0)
    i_dest = int(np.floor(problem.destination_m / sim.profile.step_m))
    v_low = max(1.0, min(problem.start_speed_mps, v_top) * 0.2)
    prefix = np.full(len(positions), np.inf)  # caps fixed for the stretches before timing points

    def build(v_cruise, ending, pulse_glide):
        cap = np.minimum(prefix, v_cruise)
        # pulse and glide: around the cruise speed, under the ceiling; else: the capped ceiling
        target = np.minimum(grid, prefix) if pulse_glide else np.minimum(grid, cap)
        if ending is not None:
            target = np.minimum(target, ending)
        u = follow_profile(sim.params, sim.effects, sim.profile.cells, target, sim.profile.step_m,
                           problem.segment_origin_m,
                           problem.segment_length_m, problem.first_segment, problem.n_segments, problem.start_m,
                           problem.start_speed_mps, problem.start_time_s, sim.dt_s, problem.destination_m, t_max,
                           pulse_glide, cap)
        traj = problem.simulate(u, time_limit_s=t_max)
        return u, traj

    # timing points passed too early: cap the stretch before each, in order
    previous = problem.start_m
    for window in problem.timing_points:
        if window.earliest_s is None:
            previous = window.position_m
            continue
        aim_w = window.earliest_s + (0.25 * (window.latest_s - window.earliest_s) if window.latest_s else 2.0)

        def passing(v, w=window):
            _, traj = build(v, None, False)
            t_pass, _ = problem.passing(traj)
            idx = problem.timing_points.index(w)
            return (t_pass[idx] if np.isfinite(t_pass[idx]) else np.inf), None

        if passing(v_top)[0] < window.earliest_s:
            # dawdle over the first half of the stretch, then pass the point at speed
            stretch = (positions >= previous - sim.profile.step_m) & (
                positions < previous + 0.5 * (window.position_m - previous))
            free = prefix.copy()

            def passing_capped(v, w=window, free=free, stretch=stretch):
                prefix[:] = free
                prefix[stretch] = np.minimum(prefix[stretch], v)
                return passing(v_top, w)

            tried = _secant(passing_capped, aim_w, v_low, v_top, max_iterations, 1.0)
            v_cap = min(tried, key=lambda q: abs(q[1] - aim_w))[0]
            prefix[:] = free
            prefix[stretch] = np.minimum(prefix[stretch], v_cap)
        previous = window.position_m

    aim = problem.aim_arrival_s - 1.0  # a little early: the optimiser stops a late train at its aim
    tol = problem.tolerances

    def solve_cruise(ending, pulse_glide=False):
        """The cruise speed for an on-time arrival; None if even the top speed is late."""
        u_fast, traj_fast = build(v_top, ending, pulse_glide)
        if traj_fast.status != "stopped" or traj_fast.arrival_time_s > problem.arrival_time_s + tol.arrival_time_s:
            return None, traj_fast

        def arrival(v):
            u, traj = build(v, ending, pulse_glide)
            return (traj.arrival_time_s if traj.status == "stopped" else np.inf), (u, traj)

        tried = _secant(arrival, aim, v_low, v_top, max_iterations, 0.4)
        stopped = [q for q in tried if q[2][1].status == "stopped"]
        on_time = [q for q in stopped if q[1] <= problem.aim_arrival_s - 0.05]
        v, _, (u, traj) = max(on_time, key=lambda q: q[1]) if on_time else min(stopped, key=lambda q: abs(q[1] - aim))
        return (v, u, traj), traj

    found, fastest = solve_cruise(None)
    if found is None:
        raise InputError(where, "arrival_time_s",
                         f"cannot arrive at {problem.destination_m:g} m by {problem.arrival_time_s:.1f} s: the "
                         f"fastest feasible driving from {problem.start_m:g} m arrives at "
                         f"{fastest.arrival_time_s:.1f} s")
    pulse, _ = solve_cruise(None, True)
    options = [(found, None)] + ([(pulse, None)] if pulse is not None else [])
    v_cruise = found[0]
    for frac in brake_fractions:
        if frac >= 1.0:
            continue
        v_brake = frac * v_cruise
        ending = coast_brake_curve(sim.params, sim.effects, sim.profile.cells, sim.profile.step_m, len(positions),
                                   i_start, i_dest, v_brake)
        for pulse_glide in (False, True):
            cand, _ = solve_cruise(ending, pulse_glide)
            if cand is not None:
                options.append((cand, v_brake))
    feasible = [(c, vb) for c, vb in options if problem.trajectory_residuals(c[2]).feasible
                and c[2].arrival_time_s <= problem.arrival_time_s]
    pool = feasible or options
    (v, u, traj), v_brake = min(pool, key=lambda o: o[0][2].net_energy_j)
    return FeasibleStart(u=u, cruise_speed_mps=float(v), brake_speed_mps=v_brake, trajectory=traj,
                         residuals=problem.trajectory_residuals(traj), candidates=len(options))


__all__ = ["FeasibleStart", "coast_brake_curve", "feasible_start", "follow_profile"]

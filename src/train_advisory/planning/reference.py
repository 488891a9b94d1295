"""An independent optimum of the same problem: dynamic programming over (position, speed).

CMA-ES gives no certificate, so the optimiser is checked against this solver. It uses the same
model (the kernel's forces and electric power on the same track profile) and the same decision
space — ``u`` constant over each segment of the problem — but a different method and a different
discretisation:

- stages are the segment boundaries; the state is the speed on a grid of ``speed_step_mps``;
- each segment is integrated in *position* (``d(v^2/2)/ds = a``, Heun's method with
  ``substeps`` sub-steps; time and energy by the trapezoid rule in time), for each ``u`` of
  ``n_controls`` levels evenly spread over [-1, 1];
- a run is feasible if it never exceeds the limit at a sub-step and never stops before the last
  segment; on the last segment ``u`` is continuous, chosen by bisection to stop at the
  destination;
- the cost is ``E + lambda T`` (``E`` net energy, ``T`` running time); the value function is
  interpolated linearly in speed; ``lambda`` is bisected until ``T`` meets the scheduled time.

``energy_kwh`` is corrected to the exact scheduled time with the multiplier. It approximates
the continuous optimum by three grids — speed step, control levels, sub-steps —
and converges as they are refined (``tests/test_reference_dp.py`` shows it). The policy is read
forward from the exact start state, re-optimising at each real (off-grid) speed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import prange

from train_advisory._jit import jit
from train_advisory.model.track_profile import cell_at
from train_advisory.planning.problem import JourneyProblem
from train_advisory.sim.kernel import I_E_CONS, I_E_REGEN, N_STATE, derivatives, speed_limit_at
from train_advisory.units import J_PER_KWH

INF = 1e300


@dataclass(frozen=True)
class GridSettings:
    speed_step_mps: float = 0.25
    n_controls: int = 41
    substeps: int = 8


@jit
def _derivatives(p, fx, cells, s, v, u, out):
    return derivatives(p, fx, cells, cell_at(cells, s), s, v, u, out)


@jit
def _segment(p, fx, cells, s_a, s_b, v0, u, substeps, allow_stop):
    """Integrate one segment in position from speed v0 with command u.
    Returns (feasible, v_end, dt, dE, s_stop) — s_stop < s_b only when the train stopped."""
    out = np.zeros(N_STATE)
    h = (s_b - s_a) / substeps
    s = s_a
    w = 0.5 * v0 * v0
    t = 0.0
    e = 0.0
    v = v0
    a0 = _derivatives(p, fx, cells, s, v, u, out)
    pw0 = out[I_E_CONS] - out[I_E_REGEN]
    for _ in range(substeps):
        # Heun on w = v^2 / 2 in position
        w1 = w + h * a0
        v1 = np.sqrt(2.0 * w1) if w1 > 0.0 else 0.0
        a1 = _derivatives(p, fx, cells, s + h, v1, u, out)
        w_new = w + 0.5 * h * (a0 + a1)
        if w_new <= 0.0:
            if not allow_stop:
                return False, 0.0, 0.0, 0.0, s
            # stop inside the sub-step: constant deceleration from v
            decel = -0.5 * (a0 + a1)
            ds = w / decel if decel > 0.0 else h
            dt = v / decel if decel > 0.0 else 0.0
            e += pw0 * dt  # aux-dominated tail
            return True, 0.0, t + dt, e, s + ds
        v_new = np.sqrt(2.0 * w_new)
        if v_new > speed_limit_at(cells, s + h) + 1e-9:
            return False, v_new, 0.0, 0.0, s
        a_new = _derivatives(p, fx, cells, s + h, v_new, u, out)
        pw_new = out[I_E_CONS] - out[I_E_REGEN]
        dt = h / (0.5 * (v + v_new))
        t += dt
        e += 0.5 * (pw0 + pw_new) * dt
        s += h
        w = w_new
        v = v_new
        a0 = a_new
        pw0 = pw_new
    return True, v, t, e, s_b


@jit
def _final_segment(p, fx, cells, s_a, s_b, v0, substeps):
    """The u in [-1, 1] that stops the train at s_b, by bisection; returns (ok, u, dt, dE)."""
    lo = -1.0
    hi = 1.0
    ok_lo, _, _, _, stop_lo = _segment(p, fx, cells, s_a, s_b, v0, lo, substeps * 4, True)
    if not ok_lo or stop_lo > s_b:
        return False, 0.0, 0.0, 0.0
    best_t = 0.0
    best_e = 0.0
    best_u = lo
    found = False
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        ok, v_end, dt, de, s_stop = _segment(p, fx, cells, s_a, s_b, v0, mid, substeps * 4, True)
        if ok and s_stop < s_b - 1e-3:
            lo = mid
            best_u, best_t, best_e, found = mid, dt, de, True
        else:
            hi = mid
    if not found:
        return False, 0.0, 0.0, 0.0
    # the last feasible try stopped within the bisection tolerance of s_b
    return True, best_u, best_t, best_e


@jit
def _interp(values, v, dv):
    x = v / dv
    i = int(x)
    if i >= values.shape[0] - 1:
        return values[values.shape[0] - 1] if x <= values.shape[0] - 1 + 1e-9 else INF
    f = x - i
    a = values[i]
    b = values[i + 1]
    if a >= INF or b >= INF:
        return INF
    return (1.0 - f) * a + f * b


@jit
def _best_control(p, fx, cells, bounds, k, v, controls, substeps, lam, next_value, dv):
    """The control level minimising E + lambda T + V_{k+1} on segment k from speed v.
    Returns (cost, index or -1, v_end, dt, dE)."""
    best, best_c, best_v, best_dt, best_de = INF, -1, 0.0, 0.0, 0.0
    for c in range(controls.shape[0]):
        ok, v_end, dt, de, _ = _segment(p, fx, cells, bounds[k], bounds[k + 1], v, controls[c], substeps, False)
        if not ok:
            continue
        nxt = _interp(next_value, v_end, dv)
        if nxt >= INF:
            continue
        cost = de + lam * dt + nxt
        if cost < best:
            best, best_c, best_v, best_dt, best_de = cost, c, v_end, dt, de
    return best, best_c, best_v, best_dt, best_de


@jit(parallel=True)
def _backward(p, fx, cells, bounds, speeds, controls, substeps, lam, value_out):
    n_seg = bounds.shape[0] - 1
    m = speeds.shape[0]
    dv = speeds[1] - speeds[0]
    # last segment
    for j in prange(m):
        ok, _, dt, de = _final_segment(p, fx, cells, bounds[n_seg - 1], bounds[n_seg], speeds[j], substeps)
        value_out[n_seg - 1, j] = de + lam * dt if ok else INF
    for k in range(n_seg - 2, -1, -1):
        for j in prange(m):
            value_out[k, j] = _best_control(p, fx, cells, bounds, k, speeds[j], controls, substeps, lam,
                                            value_out[k + 1], dv)[0]


@jit
def _forward(p, fx, cells, bounds, speeds, controls, substeps, lam, value, v0):
    n_seg = bounds.shape[0] - 1
    dv = speeds[1] - speeds[0]
    u = np.zeros(n_seg)
    v_at = np.zeros(n_seg + 1)
    t_at = np.zeros(n_seg + 1)
    e_total = 0.0
    v = v0
    v_at[0] = v0
    for k in range(n_seg - 1):
        _, best_c, best_v, best_dt, best_de = _best_control(p, fx, cells, bounds, k, v, controls, substeps, lam,
                                                            value[k + 1], dv)
        if best_c < 0:
            return False, u, v_at, t_at, e_total
        u[k] = controls[best_c]
        v = best_v
        v_at[k + 1] = v
        t_at[k + 1] = t_at[k] + best_dt
        e_total += best_de
    ok, uf, dt, de = _final_segment(p, fx, cells, bounds[n_seg - 1], bounds[n_seg], v, substeps)
    if not ok:
        return False, u, v_at, t_at, e_total
    u[n_seg - 1] = uf
    t_at[n_seg] = t_at[n_seg - 1] + dt
    e_total += de
    return True, u, v_at, t_at, e_total


@dataclass(frozen=True)
class ReferenceSolution:
    """The DP optimum: per-segment command, speeds and times at the boundaries, net energy."""

    u: np.ndarray
    bounds_m: np.ndarray
    speed_mps: np.ndarray
    time_s: np.ndarray
    energy_j: float
    running_time_s: float
    time_multiplier_j_per_s: float
    grid: GridSettings
    iterations: int

    scheduled_running_time_s: float = 0.0

    @property
    def energy_at_schedule_j(self) -> float:
        """The energy corrected to the exact scheduled running time to first order: the
        multiplier is dE/dT at the optimum, so E(T_s) ~ E(T) + lambda (T - T_s)."""
        return self.energy_j + self.time_multiplier_j_per_s * (self.running_time_s - self.scheduled_running_time_s)

    @property
    def energy_kwh(self) -> float:
        return self.energy_at_schedule_j / J_PER_KWH


def solve_reference(problem: JourneyProblem, grid: GridSettings = GridSettings(), *, time_tolerance_s: float = 0.2,
                    max_iterations: int = 40) -> ReferenceSolution:
    """DP optimum meeting the problem's running time (from a standing or moving start)."""
    sim = problem.sim
    p, fx, cells = sim.params, sim.effects, sim.profile.cells
    bounds = problem.segment_bounds_m()
    v_top = float(np.max(sim.profile.speed_limit_mps(np.linspace(bounds[0], bounds[-1], 2000))))
    speeds = np.arange(0.0, v_top + grid.speed_step_mps, grid.speed_step_mps)
    controls = np.linspace(-1.0, 1.0, grid.n_controls)
    value = np.zeros((len(bounds) - 1, len(speeds)))
    target = problem.running_time_s

    def solve(lam):
        _backward(p, fx, cells, bounds, speeds, controls, grid.substeps, lam, value)
        return _forward(p, fx, cells, bounds, speeds, controls, grid.substeps, lam, value, problem.start_speed_mps)

    # bracket lambda (J per s of running time): raise it until the run is fast enough
    lo, hi = 0.0, 1e6
    ok, u, v_at, t_at, e = solve(hi)
    while ok and t_at[-1] > target + time_tolerance_s and hi < 1e10:
        lo, hi = hi, hi * 4.0
        ok, u, v_at, t_at, e = solve(hi)
    if not ok:
        raise ValueError("the reference DP found no feasible run (grid too coarse or the request impossible)")
    if t_at[-1] > target + time_tolerance_s:
        raise ValueError(f"the reference DP cannot run in {target:.1f} s (fastest on its grid: {t_at[-1]:.1f} s)")
    best = (hi, u.copy(), v_at.copy(), t_at.copy(), e)
    iterations = 0
    while iterations < max_iterations and abs(best[3][-1] - target) > time_tolerance_s:
        iterations += 1
        lam = 0.5 * (lo + hi)
        ok, u, v_at, t_at, e = solve(lam)
        if ok and t_at[-1] <= target + time_tolerance_s:
            hi = lam
            best = (lam, u.copy(), v_at.copy(), t_at.copy(), e)
        else:
            lo = lam
    lam, u, v_at, t_at, e = best
    return ReferenceSolution(u=u, bounds_m=bounds, speed_mps=v_at, time_s=problem.start_time_s + t_at, energy_j=e,
                             running_time_s=float(t_at[-1]), time_multiplier_j_per_s=lam, grid=grid,
                             iterations=iterations, scheduled_running_time_s=target)

"""The reference's dynamic programme (DP) over (position, speed), free of any driveability rule.

Stages are the segment boundaries of the plan's problem; the state is the speed at a boundary, on a
grid of ``speed_step_mps`` from 0 up to the highest *feasible* speed there (the whole-train limit,
or lower where the braking curve to a lower limit or to the stop bounds it, found by bisection:
:func:`_feasible_tops`), which is the last node. The decision is the plan's: one ``u`` per segment.
Backwards, ``V_k(v) = min_u E + lambda T + V_{k+1}(v_end)`` over ``n_controls`` levels of ``u``
evenly spread over [-1, 1], ``V_{k+1}`` interpolated linearly in speed (infeasible next to an
infeasible node); the transitions do not depend on ``lambda``, so they are integrated once per grid
(:class:`TransitionTables`). **The final stop is exact:** on the last segment ``u`` is found by
bisection so the train stops at the destination (to 1 mm), the stop integrated in speed to
``v = 0`` (:func:`~.integrator.final_stop`). Forwards, from the exact start state at the real
(off-grid) speeds: on each segment the best level, then a golden-section search for a continuous
``u`` between its neighbours (:func:`golden_section_command`), with the same integrator — so the
answer is a run of this integrator (:class:`ReferenceRun`), a command of the plan's own decision
space (continuous, segment-constant ``u``). The searches for ``lambda`` are :mod:`.solve`'s.
"""

from __future__ import annotations

import math
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from train_advisory._jit import jit
from train_advisory.planning.reference.integrator import (
    INF,
    REACHED,
    STALLED,
    STOP_TOLERANCE_M,
    STOPPED,
    Discretised,
    final_stop,
    segment,
)
from train_advisory.planning.reference.model import NO_LIMIT_MPS
from train_advisory.planning.reference.problem import GridSettings, ReferenceProblem

MAX_BUILD_THREADS = 4      # threads integrating the transition table
GOLDEN_ITERATIONS = 24    # golden-section steps of the forward pass's command (0.618^24 ~ 1e-5)


class ReferenceRun(NamedTuple):
    """A run of the DP's forward pass: the command of each segment, and the speed, the time from
    the start and the net energy from the start at each boundary."""

    u: np.ndarray
    speed_mps: np.ndarray
    elapsed_s: np.ndarray
    energy_at_j: np.ndarray

    @staticmethod
    def empty(n_segments: int) -> ReferenceRun:
        """The arrays a forward pass fills."""
        n = n_segments
        return ReferenceRun(np.zeros(n), np.zeros(n + 1), np.zeros(n + 1), np.zeros(n + 1))

    @property
    def running_time_s(self) -> float:
        return float(self.elapsed_s[-1])


class LevelTransitions(NamedTuple):
    """Every segment but the last, from every grid speed under every control level
    (``[segment, speed node, level]``): how it ended, and its end speed, time and energy."""

    status: np.ndarray          # REACHED, STOPPED, OVERSPEED or STALLED
    speed_mps: np.ndarray
    time_s: np.ndarray
    energy_j: np.ndarray


class StopTransitions(NamedTuple):
    """The exact stop on the last segment from each grid speed of its first boundary."""

    ok: np.ndarray              # a stop at the destination exists from there
    u: np.ndarray
    time_s: np.ndarray
    energy_j: np.ndarray


class SpeedGrid(NamedTuple):
    """The DP's speed nodes: per boundary a row of speeds, of which the first ``count`` are used."""

    speed_mps: np.ndarray       # [boundary, node]
    count: np.ndarray           # [boundary]




@jit
def _levels(tp, knots, pieces, nodes, node_piece, offsets, grid_v, grid_n, controls, eta, k_first, k_step, st_out,
            v_out, t_out, e_out):
    """Every segment but the last, from every grid speed (boundary 0: the start speed only; a
    stand, v = 0, is no state of a later boundary), under every control level: status and end
    speed. They bracket the commands that land on the next boundary's grid speeds. Segments
    ``k_first, k_first + k_step, ...`` (the others are another thread's: :meth:`TransitionTables.build`)."""
    n_seg = offsets.shape[0] - 1
    for k in range(k_first, n_seg - 1, k_step):
        i0 = offsets[k]
        i1 = offsets[k + 1] - 1
        for j in range(0 if k == 0 else 1, grid_n[k]):
            for c in range(controls.shape[0]):
                st, _, v, t, e = segment(tp, knots, pieces, nodes, node_piece, i0, i1, nodes[i0], grid_v[k, j],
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
    st, s, v_end, _, _ = segment(tp, knots, pieces, nodes, node_piece, i0, i1, nodes[i0], v, -1.0, eta, last)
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
        ok, u, t, e = final_stop(tp, knots, pieces, nodes, node_piece, i0, i1, grid_v[k, j], eta)
        ok_out[j] = ok
        u_out[j] = u
        t_out[j] = t
        e_out[j] = e


@jit
def _interp(values, grid_v, n, v):
    """V(v) linear between a boundary's grid speeds (sorted, the last the limit); INF above the
    top or next to an infeasible node."""
    i = grid_cell(grid_v, n, v)
    if i < 0:
        return INF
    lo = grid_v[i]
    return interp_at(values, i, (v - lo) / (grid_v[i + 1] - lo))


@jit
def grid_cell(row, n, v):
    """The cell of speed ``v`` among a boundary's grid speeds ``row[:n]`` (the index of its lower
    node; the outer cells extended), -1 above the top."""
    if v > row[n - 1] + 1e-9:
        return -1
    i = np.searchsorted(row[:n], v) - 1
    if i < 0:
        i = 0
    if i > n - 2:
        i = n - 2
    return i


@jit
def interp_at(values, i, f):
    """A boundary's values at fraction ``f`` of cell ``i``, linear; INF next to an infeasible node
    (``i < 0``: INF)."""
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
def segment_cost(tp, knots, pieces, nodes, node_piece, i0, i1, v0, u, eta, lam, value_next, grid_next, n_next):
    """A segment from v0 under u, priced: ``E + lambda T + V_{k+1}(end speed)`` (INF where it does
    not reach the segment's end or lands next to an infeasible node); then end speed, time, energy."""
    st, _, v, t, e = segment(tp, knots, pieces, nodes, node_piece, i0, i1, nodes[i0], v0, u, eta, False)
    if st != REACHED:
        return INF, v, t, e
    nxt = _interp(value_next, grid_next, n_next, v)
    if nxt >= INF:
        return INF, v, t, e
    return e + lam * t + nxt, v, t, e




@jit
def golden_section_command(tp, knots, pieces, nodes, node_piece, i0, i1, v, eta, lam, value_next, grid_next, n_next,
                           a, b, best, best_u, extra):
    """The segment's command: ``best_u`` (the best control level, costing ``best``) unless a
    golden-section search on ``[a, b]`` (its neighbours; the cost taken as unimodal there) finds a
    ``u`` whose :func:`segment_cost` plus ``extra`` (a price of the change of kind it makes, or 0)
    is lower."""
    g = 0.5 * (math.sqrt(5.0) - 1.0)
    x1 = b - g * (b - a)
    x2 = a + g * (b - a)
    f1, _, _, _ = segment_cost(tp, knots, pieces, nodes, node_piece, i0, i1, v, x1, eta, lam, value_next, grid_next,
                               n_next)
    f2, _, _, _ = segment_cost(tp, knots, pieces, nodes, node_piece, i0, i1, v, x2, eta, lam, value_next, grid_next,
                               n_next)
    for _ in range(GOLDEN_ITERATIONS):
        if f1 < f2:
            b, x2, f2 = x2, x1, f1
            x1 = b - g * (b - a)
            f1, _, _, _ = segment_cost(tp, knots, pieces, nodes, node_piece, i0, i1, v, x1, eta, lam, value_next,
                                       grid_next, n_next)
        else:
            a, x1, f1 = x1, x2, f2
            x2 = a + g * (b - a)
            f2, _, _, _ = segment_cost(tp, knots, pieces, nodes, node_piece, i0, i1, v, x2, eta, lam, value_next,
                                       grid_next, n_next)
    if f1 + extra < best:
        best, best_u = f1 + extra, x1
    if f2 + extra < best:
        best, best_u = f2 + extra, x2
    return best_u


@jit
def record_segment(k, u, v_end, t, e, u_out, v_out, t_out, e_out):
    """Segment ``k``'s command, and the state at its end: the speed, the time and energy of the
    segment added to those at its start."""
    u_out[k] = u
    v_out[k + 1] = v_end
    t_out[k + 1] = t_out[k] + t
    e_out[k + 1] = e_out[k] + e


@jit
def stop_at_destination(tp, knots, pieces, nodes, node_piece, offsets, v, eta, u_out, v_out, t_out, e_out):
    """The last segment's exact stop from speed ``v`` (:func:`~.integrator.final_stop`), recorded;
    returns whether there is one."""
    k = offsets.shape[0] - 2
    ok, u, t, e = final_stop(tp, knots, pieces, nodes, node_piece, offsets[k], offsets[k + 1] - 1, v, eta)
    if not ok:
        return False
    record_segment(k, u, 0.0, t, e, u_out, v_out, t_out, e_out)
    return True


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
            cost, _, _, _ = segment_cost(tp, knots, pieces, nodes, node_piece, i0, i1, v, controls[c], eta, lam, value,
                                         row, n_next)
            if cost < best:
                best, best_c = cost, c
        if best_c < 0:
            return False
        a = controls[best_c - 1] if best_c > 0 else controls[0]
        b = controls[best_c + 1] if best_c + 1 < nc else controls[nc - 1]
        best_u = golden_section_command(tp, knots, pieces, nodes, node_piece, i0, i1, v, eta, lam, value, row, n_next,
                                        a, b, best, controls[best_c], 0.0)
        _, v_end, t, e = segment_cost(tp, knots, pieces, nodes, node_piece, i0, i1, v, best_u, eta, lam, value, row,
                                      n_next)
        record_segment(k, best_u, v_end, t, e, u_out, v_out, t_out, e_out)
        v = v_end
    return stop_at_destination(tp, knots, pieces, nodes, node_piece, offsets, v, eta, u_out, v_out, t_out, e_out)


def _speed_grid(rp: ReferenceProblem, d: Discretised, dv: float) -> SpeedGrid:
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
    return SpeedGrid(grid, n)


@dataclass
class TransitionTables:
    """The DP on one grid: every transition from every grid speed under every control level,
    and the exact stop from every grid speed of the last segment's start."""

    d: Discretised
    grid_v: np.ndarray
    grid_n: np.ndarray
    controls: np.ndarray
    levels: LevelTransitions
    final: StopTransitions
    start_speed_mps: float

    @staticmethod
    def build(rp: ReferenceProblem, grid: GridSettings) -> TransitionTables:
        d = Discretised.build(rp, grid.substeps)
        grid_v, grid_n = _speed_grid(rp, d, float(grid.speed_step_mps))
        controls = np.linspace(-1.0, 1.0, grid.n_controls)
        shape = (d.n_segments, grid_v.shape[1], len(controls))
        levels = LevelTransitions(np.full(shape, STALLED, dtype=np.int8), np.zeros(shape, np.float32),
                                  np.zeros(shape, np.float32), np.zeros(shape, np.float32))
        # the segments shared out among the cores (the compiled code releases the GIL)
        n_threads = max(1, min(len(os.sched_getaffinity(0)), MAX_BUILD_THREADS, d.n_segments))
        args = (d.tp, d.knots, d.pieces, d.nodes, d.node_piece, d.offsets, grid_v, grid_n, controls, d.eta)
        if n_threads == 1:
            _levels(*args, 0, 1, *levels)
        else:
            with ThreadPoolExecutor(n_threads) as pool:
                for f in [pool.submit(_levels, *args, i, n_threads, *levels) for i in range(n_threads)]:
                    f.result()
        m = grid_v.shape[1]
        final = StopTransitions(np.zeros(m, dtype=np.bool_), np.zeros(m), np.zeros(m), np.zeros(m))
        _final_transitions(d.tp, d.knots, d.pieces, d.nodes, d.node_piece, d.offsets, grid_v, grid_n, d.eta, *final)
        return TransitionTables(d, grid_v, grid_n, controls, levels, final, rp.start_speed_mps)

    def values(self, lam: float) -> np.ndarray:
        """The value function ``V_k(v)`` at the time price ``lam`` (J per s), on the grid."""
        value = np.zeros((self.d.n_segments, self.grid_v.shape[1]))
        f = self.final
        _backward(self.grid_v, self.grid_n, *self.levels, f.ok, f.time_s, f.energy_j, lam, value)
        return value

    def forward(self, lam_a: float, value_a: np.ndarray, lam_b: float = 0.0, value_b: np.ndarray | None = None,
                k_switch: int | None = None) -> ReferenceRun | None:
        """The run at the real speeds (:func:`_forward`); None where the policy finds no feasible run."""
        d = self.d
        n = d.n_segments
        run = ReferenceRun.empty(n)
        ok = _forward(d.tp, d.knots, d.pieces, d.nodes, d.node_piece, d.offsets, self.grid_v, self.grid_n,
                      self.controls, d.eta, lam_a, value_a, lam_b, value_a if value_b is None else value_b,
                      n if k_switch is None else k_switch, self.start_speed_mps, *run)
        return run if ok else None

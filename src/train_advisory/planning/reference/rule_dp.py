"""The reference's DP under the driveability rule: the optimum a plan made driveable is measured against.

The free optimum (:mod:`.free_dp`) chatters (power and coasting alternating from one segment to the
next at cruise), which no driver can follow, so a plan made driveable is measured against the
optimum under the *same* rule (the kinds and the rule: :mod:`train_advisory.planning.drive_rule`,
shared with the phase search and free of engine code). The state at a boundary also carries the
kind of the segment before it (power, hold, coast, brake) and how many segments of that kind end
there (counted up to the most any boundary needs). Two things make the answer meet the rule:

- **no short phase**: a change of kind is allowed only after a phase that is certainly no
  shorter than ``min_phase_s`` on *any* run, each segment taking at least its length over the
  highest limit on it (:func:`phase_minimum_segments`); the final stop (a last phase of braking)
  is exempt, a last phase of another kind must be long too. This is stricter than the rule, which
  lets ``max_short_share`` of the phases be short, and, below the limit, than the phase's real
  duration: the answer is optimal over a slightly smaller set (its price is not estimated by
  refinement; on the journeys measured the answer costs no more than the free optimum to within
  the grid error, docs/optimiser.md);
- **a price per change of kind** ``mu`` (J; the Lagrangian relaxation of the changes-per-minute
  constraint, a jerk penalty): the DP minimises ``E + lambda T + mu N``; the search for the
  smallest ``mu`` whose run meets the rule is :mod:`.solve`'s.

The transitions are the free DP's (they do not depend on the kind, :class:`~.free_dp.TransitionTables`):
only the backward pass (:func:`_backward_rule`, each transition's cell in the next speed grid found
once) and the forward pass (:func:`_forward_rule`) carry the state; the forward pass's golden
section stays inside the band of the kind the DP chose (``drive_rule.kind_bands``), so the run has
the DP's phases (:class:`RuleTables`).
"""

from __future__ import annotations

import numpy as np

from train_advisory._jit import jit
from train_advisory.planning.drive_rule import DriveabilityRule, kind_bands, kinds_of
from train_advisory.planning.reference.free_dp import (
    ReferenceRun,
    TransitionTables,
    golden_section_command,
    grid_cell,
    interp_at,
    record_segment,
    segment_cost,
    stop_at_destination,
)
from train_advisory.planning.reference.integrator import INF, REACHED, Discretised
from train_advisory.planning.reference.model import NO_LIMIT_MPS, P_LIMIT
from train_advisory.planning.reference.problem import ReferenceProblem

UNREACHABLE = 1 << 30     # a phase minimum no count reaches: no change of kind there
PHASE_SPEED_MARGIN = 1e-3  # the speed bound of a segment raised by this share (a sub-step's speed may peak inside it)

# The state at boundary k also carries the kind q (POWER, HOLD, COAST, BRAKE: drive_rule) of the
# segment before it and how many segments c + 1 of that kind end there (c < n_count - 1; the last
# index stands for n_count or more). A change of kind costs mu and is allowed only after a phase
# certainly no shorter than min_phase_s: c + 1 >= cmin[k] (phase_minimum_segments).


@jit
def _cells(grid_v, grid_n, st_l, v_l, ix_out, fr_out):
    """Each transition's cell and fraction in the next boundary's speed grid (-1: not reached,
    or above the top): what the free DP's interpolation finds (:func:`~.free_dp.grid_cell`), found
    once for every lambda and mu (:func:`~.free_dp.interp_at` reads them)."""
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
                i = grid_cell(row, n, v)
                if i < 0:
                    continue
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
                enter = interp_at(nxt[0], i, f)
                if k == 0:
                    if enter < INF and base + enter < start_best:
                        start_best = base + enter
                    continue
                for c in range(n_cnt):
                    cn = c + 1 if c + 1 < n_cnt else n_cnt - 1
                    stay = interp_at(nxt[cn], i, f)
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
                  allowed, mu, lam_a, value_a, lam_b, value_b, k_switch, v0, u_out, v_out, t_out, e_out):
    """The free DP's forward pass under the rule: the state (kind, count) followed from the start;
    on each segment the control levels the state allows (and ``allowed[k]``: the phase structure's
    kind alone, :class:`RuleTables`), the best one, then golden section between its neighbours
    *inside its kind's band* (``bands``), so the run keeps the kinds the DP chose."""
    n_seg = offsets.shape[0] - 1
    nc = controls.shape[0]
    n_cnt = value_a.shape[2]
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
            if not allowed[k, ctl]:
                continue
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
            cost, _, _, _ = segment_cost(tp, knots, pieces, nodes, node_piece, i0, i1, v, controls[ctl], eta, lam,
                                         value[k + 1, qn, cn], row, n_next)
            if cost + extra < best:
                best, best_c, best_cn, best_extra = cost + extra, ctl, cn, extra
        if best_c < 0:
            return False
        qn = kind_c[best_c]
        nxt = value[k + 1, qn, best_cn]
        best_u = controls[best_c]
        a = controls[best_c - 1] if best_c > 0 else controls[0]
        b = controls[best_c + 1] if best_c + 1 < nc else controls[nc - 1]
        a = max(a, bands[qn, 0])
        b = min(b, bands[qn, 1])
        if b > a:
            best_u = golden_section_command(tp, knots, pieces, nodes, node_piece, i0, i1, v, eta, lam, nxt, row,
                                            n_next, a, b, best, best_u, best_extra)
        _, v_end, t, e = segment_cost(tp, knots, pieces, nodes, node_piece, i0, i1, v, best_u, eta, lam, nxt, row,
                                      n_next)
        record_segment(k, best_u, v_end, t, e, u_out, v_out, t_out, e_out)
        q, c = qn, best_cn
        v = v_end
    return stop_at_destination(tp, knots, pieces, nodes, node_piece, offsets, v, eta, u_out, v_out, t_out, e_out)


class RuleTables:
    """The DP under a driveability rule on the transitions of a :class:`~.free_dp.TransitionTables`
    (they do not depend on the kind): the kind of each control level and of each exact stop, each
    transition's cell in the next speed grid, and the phase minimum (:func:`phase_minimum_segments`).

    ``phase_kinds`` (one kind per segment, :data:`~train_advisory.planning.drive_rule.KINDS`
    indices): the DP over runs of that *phase structure* alone (each segment's command inside its
    kind's band; the last segment, the exact stop, free), whose running time varies smoothly with
    the time price where the structure-free DP's jumps from one structure to another
    (:func:`~.solve._on_schedule`)."""

    def __init__(self, rp: ReferenceProblem, tables: TransitionTables, rule: DriveabilityRule,
                 phase_kinds: np.ndarray | None = None):
        self.tables, self.rule = tables, rule
        levels = tables.levels
        ix = np.full(levels.status.shape, -1, dtype=np.int32)
        fr = np.zeros(levels.status.shape, dtype=np.float32)
        _cells(tables.grid_v, tables.grid_n, levels.status, levels.speed_mps, ix, fr)
        self.kind_c = kinds_of(tables.controls).astype(np.int64)
        n_seg = tables.d.n_segments
        self.allowed = np.ones((n_seg, len(self.kind_c)), dtype=np.bool_)
        if phase_kinds is not None:
            kinds = np.asarray(phase_kinds, dtype=np.int64)
            if kinds.shape != (n_seg,):
                raise ValueError(f"phase_kinds has {kinds.shape} entries, the problem {n_seg} segments")
            self.allowed[:-1] = self.kind_c[None, :] == kinds[:-1, None]
            ix[~self.allowed[:ix.shape[0], None, :].repeat(ix.shape[1], axis=1)] = -1
        self.ix, self.fr = ix, fr
        self.kind_f = kinds_of(tables.final.u).astype(np.int64)
        self.bands = kind_bands()
        self.cmin = phase_minimum_segments(rp, tables.d, rule.min_phase_s)
        finite = self.cmin[self.cmin < UNREACHABLE]
        self.n_count = int(max(finite.max() if len(finite) else 1, 1))

    def values(self, lam: float, mu: float) -> np.ndarray:
        """The value function ``V_k(kind, count, v)`` at the time price ``lam`` and the price per
        change of kind ``mu``."""
        t = self.tables
        value = np.zeros((t.d.n_segments, 4, self.n_count, t.grid_v.shape[1]))
        f = t.final
        _backward_rule(t.grid_n, self.ix, self.fr, t.levels.time_s, t.levels.energy_j, self.kind_c, f.ok, f.time_s,
                       f.energy_j, self.kind_f, self.cmin, float(self.rule.min_phase_s), lam, mu, value)
        return value

    def forward(self, mu: float, lam_a: float, value_a: np.ndarray, lam_b: float = 0.0,
                value_b: np.ndarray | None = None, k_switch: int | None = None) -> ReferenceRun | None:
        """The run under the rule at the real speeds (:func:`_forward_rule`); None where the policy
        finds no feasible run."""
        t, d = self.tables, self.tables.d
        n = d.n_segments
        run = ReferenceRun.empty(n)
        ok = _forward_rule(d.tp, d.knots, d.pieces, d.nodes, d.node_piece, d.offsets, t.grid_v, t.grid_n, t.controls,
                           self.kind_c, self.bands, self.cmin, d.eta, self.allowed, mu, lam_a, value_a, lam_b,
                           value_a if value_b is None else value_b, n if k_switch is None else k_switch,
                           t.start_speed_mps, *run)
        return run if ok else None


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

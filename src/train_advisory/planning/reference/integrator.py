"""The reference's integrator: a segment command through :mod:`.model`, in *position*.

The state is ``(w = v^2/2, t, E)`` with ``dw/ds = a``, ``dt/ds = 1/v``, ``dE/ds = P/v``, RK4 on
sub-steps (``substeps`` per segment, :class:`Discretised`) that never straddle a breakpoint of the
per-car sums (:func:`~.model.track_pieces`), no step longer than ``0.5 / substeps`` of ``w / |a|``
(so the low-speed ends are resolved), and RK4 steps in *speed* (``ds/dv = v/a``) onto the speeds
where the forces have kinks (traction and electric braking turning power-limited, the pneumatic
brake starting) and below ``V_SWITCH_MPS``: from a standstill, and the final stop down to ``v = 0``
exactly (:func:`segment`). :func:`final_stop` finds the last segment's command that stops the
train at the destination. It agrees with the engine to 1e-5 % in energy on the same commands
(:func:`simulate_command`; ``tests/planning/test_reference.py``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from train_advisory._jit import jit
from train_advisory.planning.reference.model import (
    MERGE_M,
    P_LIMIT,
    TrackPieces,
    accel_power,
    kink_speeds,
    piece_at,
    track_pieces,
    train_vector,
)
from train_advisory.planning.reference.problem import ReferenceProblem

INF = 1e300
V_SWITCH_MPS = 1.0        # below this the integrator steps in speed (standstill start, final stop)
SPEED_STEPS_END = 8       # RK4 steps in speed over [0, V_SWITCH_MPS]
STOP_TOLERANCE_M = 1e-3   # the final stop lands this close to the destination
# what a segment integration ended with
REACHED, STOPPED, OVERSPEED, STALLED = 0, 1, 2, 3


@jit
def _position_stage(tp, pieces, p, s, w, u):
    """The derivatives in position at head position s and w = v^2/2 under u in piece p:
    dw/ds, dt/ds, dE/ds."""
    v = math.sqrt(2.0 * w)
    a, pw = accel_power(tp, pieces, p, s, v, u)
    return a, 1.0 / v, pw / v


@jit
def _position_step(tp, pieces, p, s, w, u, h):
    """One RK4 step of length h in position on (w, t, E) inside piece p. Returns (ok, w, dt, dE);
    not ok when a stage's w is not positive."""
    k1w, k1t, k1e = _position_stage(tp, pieces, p, s, w, u)
    w2 = w + 0.5 * h * k1w
    if w2 <= 0.0:
        return False, 0.0, 0.0, 0.0
    k2w, k2t, k2e = _position_stage(tp, pieces, p, s + 0.5 * h, w2, u)
    w3 = w + 0.5 * h * k2w
    if w3 <= 0.0:
        return False, 0.0, 0.0, 0.0
    k3w, k3t, k3e = _position_stage(tp, pieces, p, s + 0.5 * h, w3, u)
    w4 = w + h * k3w
    if w4 <= 0.0:
        return False, 0.0, 0.0, 0.0
    k4w, k4t, k4e = _position_stage(tp, pieces, p, s + h, w4, u)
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
        p = p_fixed if p_fixed >= 0 else piece_at(knots, si)
        a, pw = accel_power(tp, pieces, p, si, vi, u)
        if a * dv <= 0.0:
            return False, s, 0.0, 0.0
        k_s[i] = vi / a
        k_t[i] = 1.0 / a
        k_e[i] = pw / a
    ds = dv / 6.0 * (k_s[0] + 2.0 * (k_s[1] + k_s[2]) + k_s[3])
    return (True, s + ds, dv / 6.0 * (k_t[0] + 2.0 * (k_t[1] + k_t[2]) + k_t[3]),
            dv / 6.0 * (k_e[0] + 2.0 * (k_e[1] + k_e[2]) + k_e[3]))


@jit
def _speed_steps(tp, knots, pieces, s, v, t, e, u, dv):
    """``SPEED_STEPS_END`` RK4 steps in speed of ``dv`` each from (s, v, t, E), the piece looked up
    per stage: the start from a standstill and the final stop. Returns (ok, s, v, t, E); not ok,
    with the state before it, at a step whose acceleration has not the sign of dv."""
    for _ in range(SPEED_STEPS_END):
        ok, s, dt, de = _speed_step(tp, knots, pieces, -1, s, v, u, dv)
        if not ok:
            return False, s, v, t, e
        v += dv
        t += dt
        e += de
    return True, s, v, t, e


@jit
def segment(tp, knots, pieces, nodes, node_piece, i0, i1, s0, v0, u, eta, allow_stop, enforce_limit=True):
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
        ok, s, v, t, e = _speed_steps(tp, knots, pieces, s, v, t, e, u, (V_SWITCH_MPS - v) / SPEED_STEPS_END)
        if not ok:
            return STALLED, s, v, t, e
        v = V_SWITCH_MPS
        if s >= s_end:
            return STALLED, s, v, t, e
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
        k1, k2, k3, k4 = kink_speeds(tp, pieces, p, u)
        while s < x_end:
            h = x_end - s
            a0, _ = accel_power(tp, pieces, p, s, v, u)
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
            for kx in (k2, k3, k4):
                if kx > 0.0 and (v - kx) * (v1 - kx) < 0.0 and (kink == 0.0 or abs(kx - v) < abs(kink - v)):
                    kink = kx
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
                ok, s, v, t, e = _speed_steps(tp, knots, pieces, s, v, t, e, u, -v / SPEED_STEPS_END)
                if not ok:
                    return STALLED, s, v, t, e
                return STOPPED, s, 0.0, t, e
        i += 1
    return REACHED, s, v, t, e


@jit
def final_stop(tp, knots, pieces, nodes, node_piece, i0, i1, v0, eta):
    """The u in [-1, 1] that stops the train at nodes[i1] from nodes[i0] at v0 (bisection on the
    stop position, to STOP_TOLERANCE_M). Returns (ok, u, t, E)."""
    dest = nodes[i1]
    st, s, _, t, e = segment(tp, knots, pieces, nodes, node_piece, i0, i1, nodes[i0], v0, -1.0, eta, True)
    if st != STOPPED or s > dest + STOP_TOLERANCE_M:
        return False, 0.0, 0.0, 0.0          # cannot stop in time
    if s >= dest - STOP_TOLERANCE_M:
        return True, -1.0, t, e
    lo = -1.0
    hi = 1.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        st, s, _, t, e = segment(tp, knots, pieces, nodes, node_piece, i0, i1, nodes[i0], v0, mid, eta, True)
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
        st, s, v, dt, de = segment(tp, knots, pieces, nodes, node_piece, offsets[k], offsets[k + 1] - 1,
                                    nodes[offsets[k]], v, u[k], eta, True, False)
        t += dt
        e += de
        v_out[k + 1] = v
        t_out[k + 1] = t
        e_out[k + 1] = e
        if st != REACHED:
            return st, k, s, t, e
    return REACHED, n_seg - 1, s, t, e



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
    def build(rp: ReferenceProblem, substeps: int, pieces: TrackPieces | None = None) -> Discretised:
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


"""What the train feels along the line: per-car sums as exact piecewise-linear functions of the
head position.

The simulator needs, at any head position ``s``, the gradient and curve forces summed over the
cars at their own positions (paper eqs. 4-5), the wind, the tunnel drag and the speed limit that
applies to the whole train. Car ``i`` of ``n`` has its centre at ``s - (i + 1/2) L / n``;
positions behind the line origin take the first value of each profile.

Each of those sums is piecewise linear in ``s`` (gradients, tunnels and limits are piecewise
constant per car, clothoid curvature and the forecast wind piecewise linear), with breakpoints
where some car centre crosses a breakpoint of the line: a gradient change, a curve end, a tunnel
portal, a wind point, the line origin. :class:`TrackCells` holds them exactly: the sorted
breakpoints (``knot_m``) and, per cell between two breakpoints, each term's value at the cell's
start and its slope. Inside a cell the model is smooth, so the engine ends its steps on the
breakpoints (the event rules in :mod:`train_advisory.sim.kernel`) and keeps RK4's fourth order.

The speed limit for a head position is the one that keeps the *whole train* under the limit: the
minimum of the line limit over ``[s - L, s]`` (a train may only speed up once its tail has left a
restriction), capped by the train's own maximum speed; it is constant per cell (its breakpoints
are the limit changes and those changes plus the train length).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from train_advisory._jit import jit, jit_inline
from train_advisory.model.forces import sin_slope
from train_advisory.model.line import Line
from train_advisory.model.train import Train
from train_advisory.model.wind import WindProfile

KNOT_MERGE_M = 1e-6          # breakpoints closer than this are one breakpoint
TARGET_GRID_STEP_M = 1.0     # grid of head positions on which speed targets are tabulated


class TrackCells(NamedTuple):
    """Piecewise-linear track terms; cell ``i`` covers ``[knot_m[i], knot_m[i + 1])`` and the
    first and last cells extend to minus and plus infinity. Value at ``s`` in cell ``i``:
    ``x0[i] + x1[i] * (s - knot_m[i])``."""

    knot_m: np.ndarray               # (n + 1,) cell boundaries, increasing
    sin_slope0: np.ndarray           # mean over cars of sin(theta), + uphill
    sin_slope1: np.ndarray           # its slope, 1/m
    curvature0_per_m: np.ndarray     # mean over cars of 1/R
    curvature1_per_m2: np.ndarray
    wind0_mps: np.ndarray            # mean over cars of the along-track wind, + tailwind
    wind1_per_s: np.ndarray          # its slope, (m/s)/m
    tunnel_c_n_per_mps2: np.ndarray  # extra drag of the cars inside tunnels (constant per cell)
    tunnel_fraction: np.ndarray      # share of the cars inside a tunnel (constant per cell)
    speed_limit_mps: np.ndarray      # limit for the whole train (constant per cell)


class TrackTerms(NamedTuple):
    sin_slope: float
    curvature_per_m: float
    wind_mps: float
    tunnel_c_n_per_mps2: float
    tunnel_fraction: float


@jit_inline
def cell_at(cells, s):
    """The cell holding head position ``s`` (binary search)."""
    knots = cells.knot_m
    n = knots.shape[0] - 1
    lo = 0
    hi = n - 1
    while lo < hi:
        mid = (lo + hi + 1) // 2
        if knots[mid] <= s:
            lo = mid
        else:
            hi = mid - 1
    return lo


@jit_inline
def cell_end_m(cells, i):
    """Where cell ``i`` ends (infinity for the last)."""
    return cells.knot_m[i + 1]


@jit_inline
def terms_in_cell(cells, i, s):
    """(sin_slope, curvature, wind, tunnel_c, tunnel_fraction) at ``s`` with cell ``i``'s formula
    (its smooth extension when ``s`` is slightly outside)."""
    d = s - cells.knot_m[i]
    return (cells.sin_slope0[i] + cells.sin_slope1[i] * d, cells.curvature0_per_m[i] + cells.curvature1_per_m2[i] * d,
            cells.wind0_mps[i] + cells.wind1_per_s[i] * d, cells.tunnel_c_n_per_mps2[i], cells.tunnel_fraction[i])


@jit
def _terms_at(cells, s, out):
    for j in range(s.shape[0]):
        i = cell_at(cells, s[j])
        t = terms_in_cell(cells, i, s[j])
        for k in range(5):
            out[j, k] = t[k]
        out[j, 5] = cells.speed_limit_mps[i]


@jit
def _lowest_limit(cells, start, end, out):
    for j in range(start.shape[0]):
        i = cell_at(cells, start[j])
        low = cells.speed_limit_mps[i]
        n = cells.speed_limit_mps.shape[0]
        while i + 1 < n and cells.knot_m[i + 1] < end[j]:
            i += 1
            if cells.speed_limit_mps[i] < low:
                low = cells.speed_limit_mps[i]
        out[j] = low


@dataclass(frozen=True)
class TrackProfile:
    line: Line
    train_length_m: float
    cars: int
    cells: TrackCells
    step_m: float = TARGET_GRID_STEP_M   # grid on which speed targets are tabulated

    @property
    def position_m(self) -> np.ndarray:
        """The grid of head positions for tabulated speed targets (``step_m`` apart)."""
        return np.arange(int(np.ceil(self.line.length_m / self.step_m)) + 2) * self.step_m

    @property
    def n_cells(self) -> int:
        return len(self.cells.speed_limit_mps)

    def terms(self, position_m) -> TrackTerms:
        """The track terms at head positions (arrays)."""
        s = np.atleast_1d(np.asarray(position_m, dtype=float))
        out = np.zeros((len(s), 6))
        _terms_at(self.cells, np.ascontiguousarray(s), out)
        shape = np.shape(position_m)
        return TrackTerms(*(out[:, k].reshape(shape) for k in range(5)))

    def speed_limit_mps(self, position_m) -> np.ndarray:
        s = np.atleast_1d(np.asarray(position_m, dtype=float))
        out = np.zeros((len(s), 6))
        _terms_at(self.cells, np.ascontiguousarray(s), out)
        return out[:, 5].reshape(np.shape(position_m))

    def lowest_limit_mps(self, start_m, end_m) -> np.ndarray:
        """The lowest whole-train speed limit over the head positions ``[start_m, end_m)`` (an
        empty or reversed span gives the limit at ``start_m``). Element-wise for arrays of spans,
        e.g. the segments of a plan."""
        start, end = np.broadcast_arrays(np.asarray(start_m, dtype=float), np.asarray(end_m, dtype=float))
        out = np.zeros(start.size)
        _lowest_limit(self.cells, np.ascontiguousarray(start.ravel()), np.ascontiguousarray(end.ravel()), out)
        return out.reshape(start.shape)


def car_offsets_m(train_length_m: float, cars: int) -> np.ndarray:
    """Distance from the head to each car centre."""
    return (np.arange(cars) + 0.5) * train_length_m / cars


def _line_breakpoints(line: Line, wind: WindProfile) -> np.ndarray:
    pts = [np.zeros(1), line.gradients.starts_m, np.asarray(wind.position_m, dtype=float)]
    pts += [np.array([c.start_m, c.end_m]) for c in line.curves]
    pts += [np.array([t.start_m, t.end_m]) for t in line.tunnels]
    return np.concatenate(pts)


def _per_car_terms(line: Line, train: Train, wind: WindProfile, head: np.ndarray) -> np.ndarray:
    """(sin_slope, curvature, wind, tunnel_c, tunnel_fraction) means over the cars at ``head``."""
    offsets = car_offsets_m(train.length_m, train.cars)
    sin_values = sin_slope(line.gradients.values)
    out = np.zeros((len(head), 5))
    for off in offsets:
        pos = np.maximum(head - off, 0.0)
        idx = np.clip(np.searchsorted(line.gradients.starts_m, pos, side="right") - 1, 0, len(sin_values) - 1)
        out[:, 0] += sin_values[idx]
        out[:, 1] += line.curvature_per_m(pos)
        out[:, 2] += wind(pos)
        for tunnel in line.tunnels:
            inside = (pos >= tunnel.start_m) & (pos < tunnel.end_m)
            out[:, 4] += np.where(inside, 1.0, 0.0)
            c = train.tunnel_c_n_per_mps2(tunnel.cross_section_m2)
            if c > 0.0:
                out[:, 3] += np.where(inside, c, 0.0)
    return out / train.cars


def build_track_profile(line: Line, train: Train, wind: WindProfile | None = None,
                        step_m: float = TARGET_GRID_STEP_M) -> TrackProfile:
    wind = wind or WindProfile.calm()
    offsets = car_offsets_m(train.length_m, train.cars)
    base = _line_breakpoints(line, wind)
    limit_starts = line.speed_limits.starts_m
    limit_ends = np.append(limit_starts[1:], np.inf)
    knots = np.concatenate([(base[:, None] + offsets[None, :]).ravel(), limit_starts, limit_ends[:-1] + train.length_m,
                            [line.length_m]])
    knots = np.unique(knots[np.isfinite(knots)])
    keep = np.concatenate([[True], np.diff(knots) > KNOT_MERGE_M])
    knots = knots[keep]
    # cells: (-inf, k0), [k0, k1), ..., [k_last, inf)
    starts = np.concatenate([[-np.inf], knots])
    ends = np.concatenate([knots, [np.inf]])
    finite = np.isfinite(starts) & np.isfinite(ends)
    mid = np.where(finite, 0.5 * (np.where(finite, starts, 0.0) + np.where(finite, ends, 0.0)),
                   np.where(np.isinf(starts), ends - 1.0, starts + 1.0))
    delta = np.where(finite, 0.25 * np.minimum(np.where(finite, ends - starts, 1.0), 2.0), 0.5)
    at_mid = _per_car_terms(line, train, wind, mid)
    lo = _per_car_terms(line, train, wind, mid - delta)
    hi = _per_car_terms(line, train, wind, mid + delta)
    slope = (hi - lo) / (2.0 * delta[:, None])
    slope[:, [0, 3, 4]] = 0.0                     # piecewise constant per cell
    slope[~finite] = 0.0                          # the outer cells hold their values
    anchor = np.where(np.isfinite(starts), starts, mid)   # where each cell's formula is written
    value0 = at_mid - slope * (mid - anchor)[:, None]
    knot_m = np.concatenate([anchor[:1], knots, [np.inf]])
    limit = np.full(len(mid), np.inf)
    for start, end, value in zip(limit_starts, limit_ends, line.speed_limits.values):
        # head positions at which some part of the train is on [start, end): [start, end + L)
        on = (mid >= start) & (mid < end + train.length_m)
        if start <= 0.0:
            on |= mid < 0.0
        limit[on] = np.minimum(limit[on], value)
    if train.max_speed_mps is not None:
        limit = np.minimum(limit, train.max_speed_mps)
    cells = TrackCells(
        knot_m=np.ascontiguousarray(knot_m), sin_slope0=value0[:, 0].copy(), sin_slope1=slope[:, 0].copy(),
        curvature0_per_m=value0[:, 1].copy(), curvature1_per_m2=slope[:, 1].copy(), wind0_mps=value0[:, 2].copy(),
        wind1_per_s=slope[:, 2].copy(), tunnel_c_n_per_mps2=value0[:, 3].copy(), tunnel_fraction=value0[:, 4].copy(),
        speed_limit_mps=limit)
    return TrackProfile(line=line, train_length_m=train.length_m, cars=train.cars, cells=cells, step_m=step_m)

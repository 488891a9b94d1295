"""What the train feels along the line: per-car sums as exact piecewise-linear functions of the
head position.

The simulator needs, at any head position ``s``, the gradient and curve forces summed over the
cars at their own positions (paper eqs. 4-5), the wind, the tunnel drag and the speed limit that
applies to the whole train. Car ``i`` of ``n`` has its centre at ``s - (i + 1/2) L / n``;
positions behind the line origin take the first value of each profile.

Each of those sums is piecewise linear in ``s`` (gradients, tunnels and limits are piecewise
constant per car, clothoid curvature and the forecast wind piecewise linear), with breakpoints
where some car centre crosses a breakpoint of the line: a gradient change, a curve end, a tunnel
portal, a wind point, the line origin. The cell table holds them exactly: the sorted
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
from train_advisory.model.energy import traction_power_for_pantograph_w
from train_advisory.model.forces import sin_slope
from train_advisory.model.line import Line
from train_advisory.model.train import Train
from train_advisory.model.wind import WindProfile

KNOT_MERGE_M = 1e-6          # breakpoints closer than this are one breakpoint
TARGET_GRID_STEP_M = 1.0     # grid of head positions on which speed targets are tabulated


# Columns of the cell table (this module is the only one that reads them by number). Row ``i``
# describes cell ``i`` = ``[knot_m[i], knot_m[i + 1])``; one extra last row holds only the final
# knot (+inf). The first cell extends to minus infinity. Value at ``s`` in cell ``i``:
# ``x0 + x1 * (s - knot)``. One 2-D array rather than a tuple of arrays: numba counts references
# per array at every inlined call, and ten arrays per call cost the kernel more than its physics.
KNOT_M = 0                # cell start (the first: where its constant formula is anchored)
SIN_SLOPE0 = 1            # mean over cars of sin(theta), + uphill
SIN_SLOPE1 = 2            # its slope, 1/m
CURVATURE0_PER_M = 3      # mean over cars of 1/R
CURVATURE1_PER_M2 = 4
WIND0_MPS = 5             # mean over cars of the along-track wind, + tailwind
WIND1_PER_S = 6           # its slope, (m/s)/m
TUNNEL_C_N_PER_MPS2 = 7   # extra drag of the cars inside tunnels (constant per cell)
TUNNEL_FRACTION = 8       # share of the cars inside a tunnel (constant per cell)
SPEED_LIMIT_MPS = 9       # limit for the whole train (constant per cell)
# the zones of model/zones.py, constant per cell
TRACTION_POWER_CAP_W = 10  # the most mechanical traction power (a power limit; 0 in a neutral section)
SUPPLY_ON = 11            # 0 while a pantograph is in a neutral section: no power at the pantograph
REGEN_ON = 12             # 0 where nothing is recovered (neutral section, regeneration-off zone)
ADHESION_FORCE_N = 13     # the most traction and braking force (low adhesion; inf elsewhere)
N_CELL_COLS = 14


class TrackTerms(NamedTuple):
    sin_slope: float
    curvature_per_m: float
    wind_mps: float
    tunnel_c_n_per_mps2: float
    tunnel_fraction: float


@jit_inline
def n_cells(cells):
    return cells.shape[0] - 1


@jit_inline
def cell_at(cells, s):
    """The cell holding head position ``s`` (binary search)."""
    lo = 0
    hi = cells.shape[0] - 2
    while lo < hi:
        mid = (lo + hi + 1) // 2
        if cells[mid, KNOT_M] <= s:
            lo = mid
        else:
            hi = mid - 1
    return lo


@jit_inline
def cell_end_m(cells, i):
    """Where cell ``i`` ends (infinity for the last)."""
    return cells[i + 1, KNOT_M]


@jit_inline
def cell_limit_mps(cells, i):
    return cells[i, SPEED_LIMIT_MPS]


class Cell(NamedTuple):
    """One cell of the table as scalars, read once per engine step: inside a step every stage of
    RK4 evaluates the track terms from these, without touching the table again."""

    knot_m: float
    end_m: float
    sin_slope0: float
    sin_slope1: float
    curvature0_per_m: float
    curvature1_per_m2: float
    wind0_mps: float
    wind1_per_s: float
    tunnel_c_n_per_mps2: float
    tunnel_fraction: float
    speed_limit_mps: float
    traction_power_cap_w: float
    supply_on: float
    regen_on: float
    adhesion_force_n: float


@jit_inline
def load_cell(cells, i):
    """Cell ``i`` of the table as a :class:`Cell`."""
    return Cell(cells[i, KNOT_M], cells[i + 1, KNOT_M], cells[i, SIN_SLOPE0], cells[i, SIN_SLOPE1],
                cells[i, CURVATURE0_PER_M], cells[i, CURVATURE1_PER_M2], cells[i, WIND0_MPS], cells[i, WIND1_PER_S],
                cells[i, TUNNEL_C_N_PER_MPS2], cells[i, TUNNEL_FRACTION], cells[i, SPEED_LIMIT_MPS],
                cells[i, TRACTION_POWER_CAP_W], cells[i, SUPPLY_ON], cells[i, REGEN_ON], cells[i, ADHESION_FORCE_N])


@jit_inline
def cell_terms(cell, s):
    """(sin_slope, curvature, wind, tunnel_c, tunnel_fraction) at ``s`` with the cell's formula
    (its smooth extension when ``s`` is slightly outside)."""
    d = s - cell.knot_m
    return (cell.sin_slope0 + cell.sin_slope1 * d, cell.curvature0_per_m + cell.curvature1_per_m2 * d,
            cell.wind0_mps + cell.wind1_per_s * d, cell.tunnel_c_n_per_mps2, cell.tunnel_fraction)


@jit_inline
def terms_in_cell(cells, i, s):
    """:func:`cell_terms` of cell ``i`` of the table."""
    return cell_terms(load_cell(cells, i), s)


@jit
def _terms_at(cells, s, out):
    for j in range(s.shape[0]):
        i = cell_at(cells, s[j])
        t = terms_in_cell(cells, i, s[j])
        for k in range(5):
            out[j, k] = t[k]
        out[j, 5] = cells[i, SPEED_LIMIT_MPS]


@jit
def _lowest_limit(cells, start, end, out):
    for j in range(start.shape[0]):
        i = cell_at(cells, start[j])
        low = cells[i, SPEED_LIMIT_MPS]
        n = cells.shape[0] - 1
        while i + 1 < n and cells[i + 1, KNOT_M] < end[j]:
            i += 1
            if cells[i, SPEED_LIMIT_MPS] < low:
                low = cells[i, SPEED_LIMIT_MPS]
        out[j] = low


@dataclass(frozen=True)
class TrackProfile:
    line: Line
    train_length_m: float
    cars: int
    cells: np.ndarray     # (n_cells + 1, N_CELL_COLS), the columns above
    step_m: float = TARGET_GRID_STEP_M   # grid on which speed targets are tabulated

    @property
    def position_m(self) -> np.ndarray:
        """The grid of head positions for tabulated speed targets (``step_m`` apart)."""
        return np.arange(int(np.ceil(self.line.length_m / self.step_m)) + 2) * self.step_m

    @property
    def n_cells(self) -> int:
        return self.cells.shape[0] - 1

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

    def unpowered_spans_m(self) -> list[tuple[float, float]]:
        """The head positions ``[start, end)`` where no power reaches the pantograph (a pantograph
        in a neutral section), merged: where the driver is told to coast."""
        off = self.cells[:-1, SUPPLY_ON] == 0.0
        knots = self.cells[:, KNOT_M]
        spans: list[tuple[float, float]] = []
        for i in np.flatnonzero(off):
            a, b = float(knots[i]), float(knots[i + 1])
            if spans and abs(spans[-1][1] - a) < 1e-9:
                spans[-1] = (spans[-1][0], b)
            else:
                spans.append((a, b))
        return spans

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


def _zone_knots(line: Line, train: Train) -> np.ndarray:
    """Head positions where a zone starts or stops acting on the train (see :func:`_zone_terms`)."""
    zones = line.zones
    supply = list(zones.neutral_sections) + list(zones.regeneration_off) + list(zones.power_limits)
    pts = []
    for z in supply:
        if train.pantograph_offsets_m:
            pts += [edge + o for o in train.pantograph_offsets_m for edge in (z.start_m, z.end_m)]
        else:
            pts += [z.start_m, z.end_m + train.length_m]
    for z in zones.low_adhesion:
        pts += [z.start_m, z.end_m + train.length_m]
    return np.array(pts, dtype=float)


def _overlap(zone, head: np.ndarray, behind_m: float) -> np.ndarray:
    """Whether ``[head - behind_m, head]`` meets ``zone``'s ``[start_m, end_m)`` (a point when
    ``behind_m`` is 0)."""
    return (head >= zone.start_m) & (head - behind_m < zone.end_m)


def _zone_terms(line: Line, train: Train, head: np.ndarray) -> np.ndarray:
    """(traction power cap, supply on, regeneration on, adhesion force) at head positions ``head``.

    A supply zone (neutral section, regeneration-off, power limit) acts while any pantograph is in
    it (``Train.pantograph_offsets_m``; without them, while any part of the train is); a
    low-adhesion stretch while any part of the train is on it (the axles are spread along it)."""
    zones = line.zones
    out = np.empty((len(head), 4))
    out[:, 0], out[:, 1], out[:, 2], out[:, 3] = np.inf, 1.0, 1.0, np.inf
    if not zones:
        return out
    probes = [(-o, 0.0) for o in train.pantograph_offsets_m] or [(0.0, train.length_m)]

    def under(zone) -> np.ndarray:
        hit = np.zeros(len(head), dtype=bool)
        for shift, behind in probes:
            hit |= _overlap(zone, head + shift, behind)
        return hit

    for z in zones.neutral_sections:
        inside = under(z)
        out[inside, 0], out[inside, 1], out[inside, 2] = 0.0, 0.0, 0.0
    for z in zones.regeneration_off:
        out[under(z), 2] = 0.0
    for z in zones.power_limits:
        inside = under(z)
        out[inside, 0] = np.minimum(out[inside, 0], traction_power_for_pantograph_w(train, z.max_power_w))
    weight_n = train.adhesive_weight_n
    for z in zones.low_adhesion:
        inside = _overlap(z, head, train.length_m)
        out[inside, 3] = np.minimum(out[inside, 3], z.adhesion * weight_n)
    return out


def build_track_profile(line: Line, train: Train, wind: WindProfile | None = None,
                        step_m: float = TARGET_GRID_STEP_M) -> TrackProfile:
    wind = (wind or WindProfile.calm()).as_travelled(line.chainage)   # wind files are in chainage
    offsets = car_offsets_m(train.length_m, train.cars)
    base = _line_breakpoints(line, wind)
    limit_starts = line.speed_limits.starts_m
    limit_ends = np.append(limit_starts[1:], np.inf)
    knots = np.concatenate([(base[:, None] + offsets[None, :]).ravel(), limit_starts, limit_ends[:-1] + train.length_m,
                            [line.length_m], _zone_knots(line, train)])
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
    cells = np.zeros((len(mid) + 1, N_CELL_COLS))
    cells[:, KNOT_M] = knot_m
    cells[:-1, SIN_SLOPE0], cells[:-1, SIN_SLOPE1] = value0[:, 0], slope[:, 0]
    cells[:-1, CURVATURE0_PER_M], cells[:-1, CURVATURE1_PER_M2] = value0[:, 1], slope[:, 1]
    cells[:-1, WIND0_MPS], cells[:-1, WIND1_PER_S] = value0[:, 2], slope[:, 2]
    cells[:-1, TUNNEL_C_N_PER_MPS2], cells[:-1, TUNNEL_FRACTION] = value0[:, 3], value0[:, 4]
    cells[:-1, SPEED_LIMIT_MPS] = limit
    cells[-1, SPEED_LIMIT_MPS] = limit[-1]
    zone = _zone_terms(line, train, mid)
    for col, k in ((TRACTION_POWER_CAP_W, 0), (SUPPLY_ON, 1), (REGEN_ON, 2), (ADHESION_FORCE_N, 3)):
        cells[:-1, col] = zone[:, k]
        cells[-1, col] = zone[-1, k]
    return TrackProfile(line=line, train_length_m=train.length_m, cars=train.cars, cells=cells, step_m=step_m)

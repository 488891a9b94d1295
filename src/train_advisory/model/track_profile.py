"""What the train feels along the line: per-car sums on a uniform grid of head positions.

The simulator kernel needs, at any head position ``s``, the gradient and curve forces summed over
the cars at their own positions (paper eqs. 4-5), the wind, the tunnel drag and the speed limit
that applies to the whole train. Evaluating those per car at every RK4 stage would dominate the
run time, so they are tabulated once per (line, train, wind) on a grid of ``step_m`` (1 m by
default) and interpolated linearly. Car ``i`` of ``n`` has its centre at ``s - (i + 1/2) L / n``;
positions behind the line origin take the first value of each profile.

The speed limit column is the limit for the head position that keeps the *whole train* under the
limit: the minimum of the line limit over ``[s - L, s]`` (a train may only speed up once its tail
has left a restriction), capped by the train's own maximum speed, and taken conservatively over
each grid cell.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from train_advisory.model.forces import sin_slope
from train_advisory.model.line import Line
from train_advisory.model.train import Train
from train_advisory.model.wind import WindProfile

# Columns of TrackProfile.table
COL_SIN_SLOPE = 0      # mean over cars of sin(theta) (+ uphill)
COL_CURVATURE = 1      # mean over cars of 1/R, 1/m
COL_WIND = 2           # mean over cars of the along-track wind, m/s (+ tailwind)
COL_TUNNEL_C = 3       # extra drag coefficient from the cars inside tunnels, N/(m/s)^2
COL_SPEED_LIMIT = 4    # speed limit for the whole train, m/s (piecewise constant per cell)
COL_TUNNEL_FRACTION = 5  # fraction of the cars inside a tunnel (for ModelEffects.tunnel_extra_c_n_per_mps2)
N_COLS = 6


@dataclass(frozen=True)
class TrackProfile:
    line: Line
    train_length_m: float
    cars: int
    step_m: float
    table: np.ndarray  # (n_points, N_COLS), row i at head position i * step_m

    @property
    def position_m(self) -> np.ndarray:
        return np.arange(self.table.shape[0]) * self.step_m

    def speed_limit_mps(self, position_m) -> np.ndarray:
        idx = np.clip((np.asarray(position_m) / self.step_m).astype(int), 0, self.table.shape[0] - 1)
        return self.table[idx, COL_SPEED_LIMIT]

    def lowest_limit_mps(self, start_m, end_m) -> np.ndarray:
        """The lowest whole-train speed limit over the head positions ``[start_m, end_m)`` (every
        grid cell touched counts; an empty or reversed span gives the limit of the cell holding
        ``start_m``). Element-wise for arrays of spans, e.g. the segments of a plan."""
        limit = self.table[:, COL_SPEED_LIMIT]
        start, end = np.broadcast_arrays(np.asarray(start_m, dtype=float), np.asarray(end_m, dtype=float))
        lo = np.clip((start / self.step_m).astype(int), 0, len(limit) - 1)
        hi = np.clip(np.ceil(end / self.step_m).astype(int), 1, len(limit))
        out = np.array([limit[a:max(b, a + 1)].min() for a, b in zip(lo.ravel(), hi.ravel())], dtype=float)
        return out.reshape(start.shape)

    def column(self, col: int, position_m) -> np.ndarray:
        return np.interp(position_m, self.position_m, self.table[:, col])


def car_offsets_m(train_length_m: float, cars: int) -> np.ndarray:
    """Distance from the head to each car centre."""
    return (np.arange(cars) + 0.5) * train_length_m / cars


def build_track_profile(line: Line, train: Train, wind: WindProfile | None = None,
                        step_m: float = 1.0) -> TrackProfile:
    wind = wind or WindProfile.calm()
    n = int(np.ceil(line.length_m / step_m)) + 2
    head = np.arange(n) * step_m
    offsets = car_offsets_m(train.length_m, train.cars)
    table = np.zeros((n, N_COLS))
    sin_values = sin_slope(line.gradients.values)
    for off in offsets:
        pos = np.maximum(head - off, 0.0)
        idx = np.clip(np.searchsorted(line.gradients.starts_m, pos, side="right") - 1, 0, len(sin_values) - 1)
        table[:, COL_SIN_SLOPE] += sin_values[idx]
        table[:, COL_CURVATURE] += line.curvature_per_m(pos)
        table[:, COL_WIND] += wind(pos)
        for tunnel in line.tunnels:
            inside = (pos >= tunnel.start_m) & (pos < tunnel.end_m)
            table[:, COL_TUNNEL_FRACTION] += np.where(inside, 1.0 / train.cars, 0.0)
            c = train.tunnel_c_n_per_mps2(tunnel.cross_section_m2)
            if c > 0.0:
                table[:, COL_TUNNEL_C] += np.where(inside, c / train.cars, 0.0)
    table[:, :COL_TUNNEL_C] /= train.cars

    limit = np.full(n, np.inf)
    starts = line.speed_limits.starts_m
    ends = np.append(starts[1:], line.length_m + step_m)
    for start, end, value in zip(starts, ends, line.speed_limits.values):
        # head positions at which some part of the train is on [start, end): [start, end + L)
        lo = int(np.floor(start / step_m))
        hi = int(np.ceil((end + train.length_m) / step_m))
        limit[lo:hi] = np.minimum(limit[lo:hi], value)
    if train.max_speed_mps is not None:
        limit = np.minimum(limit, train.max_speed_mps)
    table[:, COL_SPEED_LIMIT] = limit
    return TrackProfile(line=line, train_length_m=train.length_m, cars=train.cars, step_m=step_m,
                        table=np.ascontiguousarray(table))

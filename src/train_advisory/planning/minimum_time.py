"""The minimum-time run: full traction, hold at the limit, brake at the latest point.

The speed ceiling is the line's limit for the whole train (see :mod:`track_profile`) lowered by
the braking curve in front of every limit drop and in front of the stop. Braking curves are
integrated backwards in position from each target, ``d(v^2)/ds = -2 d(s, v)``, with a deceleration
``d`` made of ``brake_fraction`` of the braking capacity plus resistance and weight. Keeping
``brake_fraction`` a little under 1 (0.95) leaves the tracking controller headroom, so it can stay
on the curve without crossing the limit. The train then follows the ceiling with the compiled
speed-target tracker (:class:`~train_advisory.sim.simulator.SpeedTargetPolicy`): it has full traction
whenever it is below the ceiling.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from train_advisory._jit import jit
from train_advisory.errors import InputError
from train_advisory.model.track_profile import cell_at, load_cell
from train_advisory.sim.kernel import brake_capacity_n, resistance_n
from train_advisory.sim.simulator import Simulator, SpeedTargetPolicy, Trajectory
from train_advisory.units import KMH_PER_MPS

DEFAULT_BRAKE_FRACTION = 0.95
DEFAULT_HOLD_MARGIN_MPS = 0.1 / KMH_PER_MPS  # aim 0.1 km/h under the ceiling: discrete tracking never crosses it


@jit
def _ceiling(p, fx, cells, step_m, limit, i_start, i_dest, brake_fraction):
    """The speed ceiling on the grid ``i * step_m``: ``limit`` (the lowest limit over each grid
    cell) lowered by the braking curves integrated backwards from every limit drop and from the
    stop at grid point ``i_dest``."""
    n = limit.shape[0]
    v = limit.copy()
    for i in range(i_dest, n):
        v[i] = 0.0
    inertia = p.mass_kg * p.rotating_mass_factor
    for i in range(i_dest - 1, i_start - 1, -1):
        v_next = v[i + 1]
        s_next = (i + 1) * step_m
        cell = load_cell(cells, cell_at(cells, s_next))
        total = brake_capacity_n(p, cell, v_next)[1]     # capped on a low-adhesion stretch
        resist, weight = resistance_n(p, fx, cell, s_next, v_next)
        decel = (brake_fraction * total + resist - weight) / inertia
        if decel < 0.05:
            decel = 0.05  # a train that cannot brake here: still give a finite curve
        v_back = np.sqrt(v_next * v_next + 2.0 * decel * step_m)
        if v_back < v[i]:
            v[i] = v_back
    return v


@dataclass(frozen=True)
class MinimumTimeRun:
    """The fastest run from ``origin_m`` to a stop at ``destination_m``."""

    trajectory: Trajectory
    ceiling_position_m: np.ndarray
    ceiling_speed_mps: np.ndarray
    origin_m: float
    destination_m: float

    @property
    def running_time_s(self) -> float:
        return self.trajectory.running_time_s


def speed_ceiling(sim: Simulator, origin_m: float, destination_m: float,
                  brake_fraction: float = DEFAULT_BRAKE_FRACTION,
                  hold_margin_mps: float = DEFAULT_HOLD_MARGIN_MPS) -> SpeedTargetPolicy:
    """The min-time speed ceiling as a target profile (limit and braking curves, 0 from the stop)."""
    prof = sim.profile
    i_dest = int(np.floor(destination_m / prof.step_m))
    i_start = max(int(np.floor(origin_m / prof.step_m)), 0)
    grid = prof.position_m
    limit = prof.lowest_limit_mps(grid, grid + prof.step_m)
    v = _ceiling(sim.params, sim.effects, prof.cells, prof.step_m, limit, i_start, i_dest, brake_fraction)
    v = np.maximum(v - hold_margin_mps, np.minimum(v, 0.0))
    # end exactly at the destination (the grid cell may start before it)
    pos = prof.position_m.copy()
    pos[i_dest] = destination_m
    return SpeedTargetPolicy(pos[: i_dest + 2], v[: i_dest + 2])


def minimum_time_run(sim: Simulator, origin_m: float, destination_m: float, *,
                     brake_fraction: float = DEFAULT_BRAKE_FRACTION,
                     hold_margin_mps: float = DEFAULT_HOLD_MARGIN_MPS) -> MinimumTimeRun:
    line = sim.line
    if not (0.0 <= origin_m < destination_m <= line.length_m):
        raise InputError(line.source or line.line_id, "journey",
                         f"need 0 <= origin < destination <= {line.length_m:g} m, "
                         f"got {origin_m:g} -> {destination_m:g}")
    ceiling = speed_ceiling(sim, origin_m, destination_m, brake_fraction, hold_margin_mps)
    traj = sim.run(ceiling, origin_m)
    if traj.status != "stopped":
        raise InputError(line.source or line.line_id, "journey",
                         f"the minimum-time run did not stop at {destination_m:g} m ({traj.status})")
    return MinimumTimeRun(traj, ceiling.position_m, ceiling.speed_mps, origin_m, destination_m)

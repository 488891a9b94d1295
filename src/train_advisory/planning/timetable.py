"""Timetable driving: the minimum-time driving style, slowed to run in a given time.

The train follows the minimum-time speed ceiling capped at a cruise speed (full traction up to
it, hold, brake at the latest point); the cruise speed is found by bisection so the run takes the
scheduled running time. This is the baseline the optimiser is compared with ("minimum-time-based
driving on the same running time") and a feasible starting point for it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from train_advisory.errors import InputError
from train_advisory.planning.minimum_time import MinimumTimeRun, minimum_time_run, speed_ceiling
from train_advisory.sim.simulator import Simulator, SpeedTargetPolicy, Trajectory


@dataclass(frozen=True)
class TimetableRun:
    trajectory: Trajectory
    cruise_speed_mps: float
    target: SpeedTargetPolicy
    minimum_time: MinimumTimeRun

    @property
    def running_time_s(self) -> float:
        return self.trajectory.running_time_s


def timetable_run(sim: Simulator, origin_m: float, destination_m: float, running_time_s: float, *,
                  tolerance_s: float = 0.25, max_iterations: int = 60) -> TimetableRun:
    fastest = minimum_time_run(sim, origin_m, destination_m)
    where = sim.line.source or sim.line.line_id
    if not running_time_s > 0:
        raise InputError(where, "running_time_s", f"must be > 0, got {running_time_s:g}")
    if running_time_s < fastest.running_time_s - tolerance_s:
        raise InputError(where, "running_time_s",
                         f"{running_time_s:.1f} s is below the minimum running time {fastest.running_time_s:.1f} s "
                         f"from {origin_m:g} m to {destination_m:g} m")
    ceiling = speed_ceiling(sim, origin_m, destination_m)
    lo, hi = 1.0, float(np.max(ceiling.speed_mps))
    best = None
    for _ in range(max_iterations):
        v_cruise = 0.5 * (lo + hi)
        target = SpeedTargetPolicy(ceiling.position_m, np.minimum(ceiling.speed_mps, v_cruise))
        traj = sim.run(target, origin_m, time_limit_s=4 * running_time_s + 600)
        if traj.status == "stopped" and (best is None or abs(traj.running_time_s - running_time_s)
                                         < abs(best[0].running_time_s - running_time_s)):
            best = (traj, v_cruise, target)
        if traj.status != "stopped" or traj.running_time_s > running_time_s:
            lo = v_cruise
        else:
            hi = v_cruise
        if best is not None and abs(best[0].running_time_s - running_time_s) <= tolerance_s:
            break
    if best is None:
        raise InputError(where, "running_time_s", f"no cruise speed runs the journey in {running_time_s:.1f} s")
    return TimetableRun(best[0], best[1], best[2], fastest)


@dataclass(frozen=True)
class RunningTime:
    """The running time a plan is asked for, with the minimum-time run it was checked against."""

    running_time_s: float
    minimum_time: MinimumTimeRun


def resolve_running_time(sim: Simulator, origin_m: float, destination_m: float, *,
                         running_time_s: float | None = None, margin_pct: float | None = None,
                         source: str = "running time") -> RunningTime:
    """``running_time_s``, or the minimum running time plus ``margin_pct`` %; never below the
    minimum running time."""
    fastest = minimum_time_run(sim, origin_m, destination_m)
    if margin_pct is not None:
        if running_time_s is not None:
            raise InputError(source, None, "give either a running time or a margin, not both")
        if not margin_pct >= 0:
            raise InputError(source, "margin", f"must be >= 0 %, got {margin_pct:g}")
        running_time_s = fastest.running_time_s * (1 + margin_pct / 100)
    if running_time_s is None:
        raise InputError(source, None, "no running time: give one, a margin, or a journey with a scheduled time")
    if running_time_s < fastest.running_time_s:
        raise InputError(source, None, f"{running_time_s:.1f} s is below the minimum running time "
                                       f"{fastest.running_time_s:.1f} s of this journey")
    return RunningTime(float(running_time_s), fastest)


def check_passing_windows(windows, fastest, running_time_s: float, source: str, chainage=None,
                          field: str = "passing_windows", start_time_s: float = 0.0) -> None:
    """An InputError naming ``field[i]`` for a passing window (:class:`~train_advisory.model.journey.
    TimingWindow`, run positions, clock times from ``start_time_s``) that no run can meet: its
    latest time before the fastest run (``fastest``, a minimum-time run from the same start)
    gets there, or its earliest time so late that the fastest run from there on arrives after
    ``running_time_s``. ``chainage`` converts positions for the message."""
    traj = fastest.trajectory
    arrival = traj.t_s[-1] - traj.t_s[0]
    for i, w in enumerate(windows):
        t_fast = float(np.interp(w.position_m, traj.position_m, traj.t_s)) - traj.t_s[0]
        where = w.position_m if chainage is None else float(chainage.chainage_m(w.position_m))
        if w.latest_s is not None and w.latest_s - start_time_s < t_fast - 0.5:
            raise InputError(source, f"{field}[{i}]",
                             f"cannot be met: the fastest run passes {where:g} m {t_fast:.1f} s after departure, "
                             f"after its latest_s {w.latest_s - start_time_s:g} s")
        if w.earliest_s is not None:
            rest = arrival - t_fast
            if w.earliest_s - start_time_s + rest > running_time_s + 0.5:
                raise InputError(source, f"{field}[{i}]",
                                 f"cannot be met: passing {where:g} m at earliest_s {w.earliest_s - start_time_s:g} s "
                                 f"leaves {running_time_s - (w.earliest_s - start_time_s):.1f} s to the destination, "
                                 f"which the fastest run needs {rest:.1f} s for")

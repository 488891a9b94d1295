"""The optimisation problem of the paper's §3.1 on the segment command.

Minimise the net electric energy over ``u`` (piecewise constant over segments of
``segment_length_m``) subject to: never over the speed limit; arrive at the destination; arrive
stopped; arrive at the scheduled time. The simulation runs until the train stops or until the
scheduled arrival time (the paper's double adaptation: a train still running then is stopped
there and fails the position and speed constraints).

Every candidate gets its constraint residuals in a :class:`Residuals`, and the constraints as
``g <= 0`` values, scaled by their tolerances, for the augmented Lagrangian.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass

import numpy as np

from train_advisory.errors import InputError
from train_advisory.model.command import SegmentCommand
from train_advisory.model.journey import MAX_RUNNING_TIME_S, TimingWindow
from train_advisory.sim.simulator import BatchResult, Simulator, Trajectory
from train_advisory.units import J_PER_KWH, KMH_PER_MPS

MAX_SEGMENTS = 2000   # the optimiser's dimension: 400 km in 200 m segments


@dataclass(frozen=True)
class Tolerances:
    """When a plan counts as meeting its constraints (the optimiser's acceptance)."""

    arrival_time_s: float = 5.0
    final_position_m: float = 10.0
    final_speed_mps: float = 0.5
    overspeed_mps: float = 0.5 / KMH_PER_MPS




@dataclass(frozen=True)
class Residuals:
    """Constraint residuals of one run; ``feasible`` against the problem's tolerances."""

    arrival_time_error_s: float
    final_position_error_m: float
    final_speed_mps: float
    max_overspeed_mps: float
    feasible: bool
    timing_window_error_s: float = 0.0       # worst time outside a timing window
    timing_window_speed_error_mps: float = 0.0

    def as_dict(self) -> dict:
        return {"arrival_time_error_s": self.arrival_time_error_s,
                "final_position_error_m": self.final_position_error_m,
                "final_speed_mps": self.final_speed_mps, "max_overspeed_mps": self.max_overspeed_mps,
                "timing_window_error_s": self.timing_window_error_s,
                "timing_window_speed_error_mps": self.timing_window_speed_error_mps}


@dataclass(frozen=True)
class JourneyProblem:
    """From (``start_m``, ``start_speed_mps``, ``start_time_s``) to a stop at ``destination_m`` at
    ``arrival_time_s``. Segments are laid from ``segment_origin_m`` (the journey's origin, also when
    replanning from mid-journey, so segment boundaries stay put)."""

    sim: Simulator
    start_m: float
    destination_m: float
    arrival_time_s: float
    start_speed_mps: float = 0.0
    start_time_s: float = 0.0
    segment_length_m: float = 200.0
    segment_origin_m: float | None = None
    tolerances: Tolerances = Tolerances()
    stop_adaptation_m: float = 1000.0   # length before the destination whose command is adapted to stop there
    timing_points: tuple[TimingWindow, ...] = ()  # intermediate windows, sorted by position
    # the search aims to arrive this much before ``arrival_time_s`` (``aim_arrival_s``); a plan is
    # on time (``Residuals.feasible``) within the tolerance of ``arrival_time_s`` itself
    time_reserve_s: float = 0.0

    def __post_init__(self):
        where = self.sim.line.source or self.sim.line.line_id
        for name in ("start_m", "destination_m", "arrival_time_s", "start_speed_mps", "start_time_s",
                     "segment_length_m", "time_reserve_s"):
            value = getattr(self, name)
            if not (isinstance(value, numbers.Real) and math.isfinite(value)):
                raise InputError(where, name, f"must be a finite number, got {value!r}")
        if self.segment_origin_m is not None and not math.isfinite(self.segment_origin_m):
            raise InputError(where, "segment_origin_m", f"must be a finite number, got {self.segment_origin_m!r}")
        if not (0.0 <= self.start_m < self.destination_m):
            raise InputError(where, "journey", f"destination {self.destination_m:g} m is not ahead of "
                                               f"{self.start_m:g} m")
        if self.destination_m > self.sim.line.length_m:
            raise InputError(where, "journey", f"destination {self.destination_m:g} m is beyond the end of the "
                                               f"line ({self.sim.line.length_m:g} m)")
        if not self.arrival_time_s > self.start_time_s:
            raise InputError(where, "arrival_time_s", "the scheduled arrival is not after the start time")
        reserve_max = min(self.tolerances.arrival_time_s, self.arrival_time_s - self.start_time_s)
        if not 0.0 <= self.time_reserve_s < reserve_max:
            raise InputError(where, "time_reserve_s", f"{self.time_reserve_s:g} s is not in [0, {reserve_max:g} s) "
                                                      f"(under the arrival tolerance and the running time)")
        if not self.segment_length_m > 0:
            raise InputError(where, "segment_length_m", "must be > 0")
        if self.segment_length_m > self.sim.line.length_m:
            raise InputError(where, "segment_length_m", f"{self.segment_length_m:g} m is longer than the line "
                                                        f"({self.sim.line.length_m:g} m)")
        if self.arrival_time_s - self.start_time_s > MAX_RUNNING_TIME_S:
            raise InputError(where, "arrival_time_s", f"a running time of {self.arrival_time_s - self.start_time_s:g} "
                                                      f"s is more than {MAX_RUNNING_TIME_S:g} s")
        segments = (self.destination_m - self.start_m) / self.segment_length_m
        if segments > MAX_SEGMENTS:
            raise InputError(where, "segment_length_m", f"{self.segment_length_m:g} m makes {math.ceil(segments)} "
                                                        f"segments over {self.destination_m - self.start_m:g} m, "
                                                        f"more than {MAX_SEGMENTS}: use longer segments")
        if self.segment_origin_m is None:
            object.__setattr__(self, "segment_origin_m", float(self.start_m))

    # -- segments ---------------------------------------------------------------------------------
    @property
    def first_segment(self) -> int:
        """The segment holding ``start_m``; a start a little behind the origin (odometry noise at
        the platform) belongs to the first segment, which the command extends backwards."""
        return max(int(np.floor((self.start_m - self.segment_origin_m) / self.segment_length_m + 1e-9)), 0)

    @property
    def n_segments(self) -> int:
        """Segments from the one holding ``start_m`` to the one holding the destination."""
        last = int(np.ceil((self.destination_m - self.segment_origin_m) / self.segment_length_m - 1e-9))
        return max(last - self.first_segment, 1)

    @property
    def segment_start_m(self) -> float:
        return self.segment_origin_m + self.first_segment * self.segment_length_m

    def segment_bounds_m(self) -> np.ndarray:
        b = self.segment_start_m + np.arange(self.n_segments + 1) * self.segment_length_m
        b[0] = max(b[0], self.start_m)
        b[-1] = min(b[-1], self.destination_m)
        return b

    def command(self, u: np.ndarray) -> SegmentCommand:
        return SegmentCommand(self.segment_start_m, self.segment_length_m, np.clip(u, -1.0, 1.0))

    @property
    def running_time_s(self) -> float:
        return self.arrival_time_s - self.start_time_s

    @property
    def aim_arrival_s(self) -> float:
        """The arrival the search aims at: the scheduled one less the time reserve."""
        return self.arrival_time_s - self.time_reserve_s

    # -- evaluation -------------------------------------------------------------------------------
    def simulate(self, u: np.ndarray, time_limit_s: float | None = None) -> Trajectory:
        return self.sim.run(self.command(u), self.start_m, start_speed_mps=self.start_speed_mps,
                            start_time_s=self.start_time_s,
                            time_limit_s=self.arrival_time_s if time_limit_s is None else time_limit_s)

    def simulate_batch(self, u_batch: np.ndarray, adapt_stop: bool = True) -> BatchResult:
        """Simulate a population; with ``adapt_stop`` the command over the last
        ``stop_adaptation_m`` of each run is offset so the train stops at the destination
        (``BatchResult.commands`` holds the commands as run)."""
        return self.sim.run_batch(u_batch, segment_start_m=self.segment_start_m,
                                  segment_length_m=self.segment_length_m, start_m=self.start_m,
                                  start_speed_mps=self.start_speed_mps, start_time_s=self.start_time_s,
                                  time_limit_s=self.aim_arrival_s,
                                  stop_at_m=self.destination_m if adapt_stop else None,
                                  adapt_segments=self.adapt_segments,
                                  checkpoints_m=[w.position_m for w in self.timing_points])

    @property
    def adapt_segments(self) -> int:
        return max(1, min(self.n_segments - 1, int(np.ceil(self.stop_adaptation_m / self.segment_length_m))))

    def residuals(self, arrival_time_s, final_position_m, final_speed_mps, max_overspeed_mps,
                  passing_time_s=(), passing_speed_mps=()) -> Residuals:
        tol = self.tolerances
        window_dt, window_dv = 0.0, 0.0
        for w, t_pass, v_pass in zip(self.timing_points, passing_time_s, passing_speed_mps):
            dt, dv = w.violation(t_pass, v_pass)
            window_dt, window_dv = max(window_dt, dt), max(window_dv, dv)
        r = Residuals(
            arrival_time_error_s=float(arrival_time_s - self.arrival_time_s),
            final_position_error_m=float(final_position_m - self.destination_m),
            final_speed_mps=float(final_speed_mps), max_overspeed_mps=float(max(max_overspeed_mps, 0.0)),
            feasible=False, timing_window_error_s=window_dt, timing_window_speed_error_mps=window_dv)
        feasible = (abs(r.arrival_time_error_s) <= tol.arrival_time_s
                    and abs(r.final_position_error_m) <= tol.final_position_m
                    and r.final_speed_mps <= tol.final_speed_mps and r.max_overspeed_mps <= tol.overspeed_mps
                    and window_dt <= 0.0 and window_dv <= 0.0)
        return dataclasses.replace(r, feasible=bool(feasible))

    def passing(self, traj: Trajectory) -> tuple[np.ndarray, np.ndarray]:
        """Passing time and speed of a trajectory at each timing point (NaN if not reached)."""
        pos = np.array([w.position_m for w in self.timing_points])
        reached = pos <= traj.final_position_m + 1e-9
        t = np.where(reached, np.interp(pos, traj.position_m, traj.t_s), np.nan)
        v = np.where(reached, np.interp(pos, traj.position_m, traj.speed_mps), np.nan)
        return t, v

    def trajectory_residuals(self, traj: Trajectory) -> Residuals:
        t_pass, v_pass = self.passing(traj)
        return self.residuals(traj.arrival_time_s, traj.final_position_m, traj.final_speed_mps,
                              traj.max_overspeed_mps, t_pass, v_pass)

    def constraint_values(self, batch: BatchResult) -> np.ndarray:
        """(n_pop, 5 + 4 per timing point) constraint values, feasible when <= 0, each in units of
        half its tolerance, against the aimed arrival (the runs end at ``aim_arrival_s``, so a late
        one is short of the stop): position too far / too short, still moving, arrived too early,
        overspeed; then for each timing point: passed too early / too late (units of 2.5 s), too
        slow / too fast (units of 0.25 m/s)."""
        tol = self.tolerances
        pos_err = batch.final_position_m - self.destination_m
        early = self.aim_arrival_s - batch.arrival_time_s
        half = 0.5
        # half the tolerance before the aim, but never earlier than the schedule's tolerance allows
        early_allowed = min(half * tol.arrival_time_s, tol.arrival_time_s - self.time_reserve_s)
        cols = [
            (pos_err - half * tol.final_position_m) / (half * tol.final_position_m),
            (-pos_err - half * tol.final_position_m) / (half * tol.final_position_m),
            (batch.final_speed_mps - half * tol.final_speed_mps) / (half * tol.final_speed_mps),
            (early - early_allowed) / (half * tol.arrival_time_s),
            batch.overspeed_integral_m / 1.0 + np.maximum(batch.max_overspeed_mps, 0.0) / tol.overspeed_mps,
        ]
        unreached = 1e3
        for j, w in enumerate(self.timing_points):
            t_pass = batch.checkpoint_time_s[:, j]
            v_pass = batch.checkpoint_speed_mps[:, j]
            missing = np.isnan(t_pass)
            for bound, sign, scale, values in ((w.earliest_s, -1.0, 2.5, t_pass), (w.latest_s, 1.0, 2.5, t_pass),
                                               (w.min_speed_mps, -1.0, 0.25, v_pass),
                                               (w.max_speed_mps, 1.0, 0.25, v_pass)):
                if bound is None:
                    cols.append(np.full(len(missing), -1.0))
                else:
                    # a margin of one unit inside the window
                    cols.append(np.where(missing, unreached, sign * (values - bound) / scale + 1.0))
        return np.column_stack(cols)

    def energy_kwh(self, batch: BatchResult) -> np.ndarray:
        return batch.net_energy_j / J_PER_KWH

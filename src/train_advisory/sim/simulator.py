"""Simulate a train on a line: one trajectory with everything recorded, or a batch of commands.

    sim = Simulator(line, train)                       # wind=None: calm
    traj = sim.run(SegmentCommand.constant(s0, s1, 0.5), start_m=s0)
    batch = sim.run_batch(u, segment_start_m=s0, segment_length_m=200.0, start_m=s0, time_limit_s=tf)

Driver inputs: a :class:`SegmentCommand` (u piecewise constant over position segments, the
optimiser's decision variable), a :class:`SpeedTargetPolicy` (a compiled speed-target tracker used
for the minimum-time run and for human-like drivers), or any Python callable ``u = f(s, v, t)``
(slow path, u held over each time step).

The simulation stops when the train comes to a stand, at ``time_limit_s`` (the paper's double
adaptation: a train still running at t_f is stopped there) or when the head passes the end of the
line.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from train_advisory.errors import InputError
from train_advisory.model.command import SegmentCommand
from train_advisory.model.line import MAX_LINE_LENGTH_M, Direction, Line
from train_advisory.model.track_profile import TrackProfile, build_track_profile
from train_advisory.model.train import MAX_CARS, MAX_TRAIN_LENGTH_M, Train
from train_advisory.model.wind import WindProfile
from train_advisory.sim import kernel
from train_advisory.sim.kernel import EffectParams, TrainParams

DEFAULT_DT_S = 0.5              # paper §3.2: RK4 with dt = 0.5 s after a convergence analysis
DEFAULT_TIME_LIMIT_S = 4 * 3600.0
_NO_CHECKPOINTS = np.zeros(0)

# Bounds on what a simulator is asked (InputError beyond them, not a MemoryError or a hang): a run
# records every step, so steps (time limit / dt) bound its memory (MAX_STEPS x 8 columns x 8 bytes
# = 128 MB); speed targets are tabulated on the grid along the line.
MIN_DT_S = 1e-3
MAX_DT_S = 10.0
MAX_STEPS = 2_000_000
MAX_GRID_CELLS = 2_000_000
SOURCE = "simulator"               # the source InputErrors of the simulator's own checks name


def check_simulator_inputs(line: Line, train: Train, dt_s: float, grid_step_m: float) -> None:
    """What :class:`Simulator` checks before it builds anything (InputError naming the value)."""
    if not (isinstance(dt_s, numbers.Real) and math.isfinite(dt_s) and MIN_DT_S <= dt_s <= MAX_DT_S):
        raise InputError(SOURCE, "dt_s", f"the time step must be within [{MIN_DT_S:g}, {MAX_DT_S:g}] s, "
                                         f"got {dt_s!r}")
    where = line.source or line.line_id
    if not (math.isfinite(line.length_m) and 0.0 < line.length_m <= MAX_LINE_LENGTH_M):
        raise InputError(where, "length_m", f"the line must be longer than 0 and at most {MAX_LINE_LENGTH_M:g} m, "
                                            f"got {line.length_m:g}")
    if not (math.isfinite(grid_step_m) and grid_step_m > 0.0) or line.length_m / grid_step_m > MAX_GRID_CELLS:
        raise InputError(SOURCE, "grid_step_m", f"{grid_step_m:g} m makes more than {MAX_GRID_CELLS} grid cells "
                                                f"over {line.length_m:g} m")
    where = train.source or train.train_id
    if isinstance(train.cars, bool) or not isinstance(train.cars, numbers.Integral) or not 1 <= train.cars <= MAX_CARS:
        raise InputError(where, "cars", f"must be a whole number from 1 to {MAX_CARS}, got {train.cars!r}")
    if not (math.isfinite(train.length_m) and 0.0 <= train.length_m <= MAX_TRAIN_LENGTH_M):
        raise InputError(where, "length_m", f"must be within [0, {MAX_TRAIN_LENGTH_M:g}] m, got {train.length_m:g}")


def check_steps(dt_s: float, start_time_s: float, time_limit_s: float) -> int:
    """The number of steps a run from ``start_time_s`` to ``time_limit_s`` may take (InputError
    when the limit is not finite or the steps are more than ``MAX_STEPS``)."""
    if not (math.isfinite(start_time_s) and math.isfinite(time_limit_s)):
        raise InputError(SOURCE, "time_limit_s", f"the start time and the time limit must be finite, got "
                                                 f"{start_time_s:g} and {time_limit_s:g} s")
    steps = int(np.ceil(max(time_limit_s - start_time_s, 0.0) / dt_s))
    if steps > MAX_STEPS:
        raise InputError(SOURCE, "dt_s", f"{time_limit_s - start_time_s:g} s at a time step of {dt_s:g} s is "
                                         f"{steps} steps, more than {MAX_STEPS}: use a larger time step")
    return steps


@dataclass(frozen=True)
class SpeedTargetPolicy:
    """Track a target speed profile (position_m, speed_mps, linear between points) with
    ``u`` in ``[u_min, u_max]``, chosen each step to reach the target one step ahead."""

    position_m: np.ndarray
    speed_mps: np.ndarray
    u_min: float = -1.0
    u_max: float = 1.0


Policy = Callable[[float, float, float], float]
DriverInput = SegmentCommand | SpeedTargetPolicy | Policy


@dataclass(frozen=True)
class Trajectory:
    """One simulated run. Arrays are per time step; ``power_w`` is the electric power at the
    pantograph (+ drawn); energies are cumulative. Work terms are totals over the run."""

    t_s: np.ndarray
    position_m: np.ndarray
    speed_mps: np.ndarray
    accel_mps2: np.ndarray
    u: np.ndarray
    power_w: np.ndarray
    consumed_j: np.ndarray
    regenerated_j: np.ndarray
    status: str
    max_overspeed_mps: float
    overspeed_integral_m: float
    traction_work_j: float
    electric_brake_work_j: float
    pneumatic_brake_work_j: float
    resistance_work_j: float
    weight_work_j: float

    @property
    def arrival_time_s(self) -> float:
        return float(self.t_s[-1])

    @property
    def running_time_s(self) -> float:
        return float(self.t_s[-1] - self.t_s[0])

    @property
    def final_position_m(self) -> float:
        return float(self.position_m[-1])

    @property
    def final_speed_mps(self) -> float:
        return float(self.speed_mps[-1])

    @property
    def consumed_total_j(self) -> float:
        return float(self.consumed_j[-1])

    @property
    def regenerated_total_j(self) -> float:
        return float(self.regenerated_j[-1])

    @property
    def net_energy_j(self) -> float:
        return self.consumed_total_j - self.regenerated_total_j

    @property
    def net_energy_j_series(self) -> np.ndarray:
        return self.consumed_j - self.regenerated_j


def concatenate(trajectories: list[Trajectory]) -> Trajectory:
    """Runs one after the other (legs of a journey) as one trajectory: energies accumulate, work
    terms add up; the time gap between runs (a dwell) is kept in ``t_s``."""
    cons, regen, parts = 0.0, 0.0, []
    for traj in trajectories:
        parts.append((traj, cons, regen))
        cons += traj.consumed_total_j
        regen += traj.regenerated_total_j
    first = trajectories[0]
    return Trajectory(
        t_s=np.concatenate([p.t_s for p, _, _ in parts]),
        position_m=np.concatenate([p.position_m for p, _, _ in parts]),
        speed_mps=np.concatenate([p.speed_mps for p, _, _ in parts]),
        accel_mps2=np.concatenate([p.accel_mps2 for p, _, _ in parts]),
        u=np.concatenate([p.u for p, _, _ in parts]),
        power_w=np.concatenate([p.power_w for p, _, _ in parts]),
        consumed_j=np.concatenate([p.consumed_j + c for p, c, _ in parts]),
        regenerated_j=np.concatenate([p.regenerated_j + r for p, _, r in parts]),
        status=trajectories[-1].status,
        max_overspeed_mps=max(tr.max_overspeed_mps for tr in trajectories),
        overspeed_integral_m=sum(tr.overspeed_integral_m for tr in trajectories),
        traction_work_j=sum(tr.traction_work_j for tr in trajectories),
        electric_brake_work_j=sum(tr.electric_brake_work_j for tr in trajectories),
        pneumatic_brake_work_j=sum(tr.pneumatic_brake_work_j for tr in trajectories),
        resistance_work_j=sum(tr.resistance_work_j for tr in trajectories),
        weight_work_j=sum(tr.weight_work_j for tr in trajectories) if first else 0.0,
    )


@dataclass(frozen=True)
class BatchResult:
    """Final values of each run of a batch (arrays of length n_pop)."""

    status: np.ndarray
    arrival_time_s: np.ndarray
    final_position_m: np.ndarray
    final_speed_mps: np.ndarray
    max_overspeed_mps: np.ndarray
    overspeed_integral_m: np.ndarray
    consumed_j: np.ndarray
    regenerated_j: np.ndarray
    commands: np.ndarray  # (n_pop, n_segments) the commands as run (adapted when stop_at_m was given)
    checkpoint_time_s: np.ndarray     # (n_pop, n_checkpoints) passing times, NaN where not reached
    checkpoint_speed_mps: np.ndarray  # (n_pop, n_checkpoints) passing speeds
    steps: np.ndarray | None = None   # RK4 steps each run took (all tries of the stop adaptation)

    @property
    def net_energy_j(self) -> np.ndarray:
        return self.consumed_j - self.regenerated_j


def model_params(train: Train) -> TrainParams:
    """The paper's parameters of ``train`` in kernel form."""
    return TrainParams(
        mass_kg=train.actual_mass_kg, rotating_mass_factor=train.rotating_mass_factor,
        davis_a_n=train.davis.a_n, davis_b_n_per_mps=train.davis.b_n_per_mps,
        davis_c_n_per_mps2=train.davis.c_n_per_mps2,
        traction_max_force_n=train.traction.max_force_n, traction_max_power_w=train.traction.max_power_w,
        ebrake_max_force_n=train.electric_brake.max_force_n, ebrake_max_power_w=train.electric_brake.max_power_w,
        pneumatic_max_force_n=train.pneumatic_brake_force_n,
        eta_t_a_per_w=train.traction_efficiency.slope_per_w, eta_t_b=train.traction_efficiency.intercept,
        eta_t_factor=train.traction_efficiency_factor,
        eta_r_c_per_w=train.recovery_efficiency.slope_per_w, eta_r_d=train.recovery_efficiency.intercept,
        eta_r_factor=train.recovery_efficiency_factor,
        aux_power_w=train.aux_power_w, curve_k_m=train.curve_resistance_k_m,
        inverse_inertia_per_kg=1.0 / (train.actual_mass_kg * train.rotating_mass_factor),
    )


def effect_params(train: Train, direction: Direction = Direction.INCREASING) -> EffectParams | None:
    """The effects beyond the paper in kernel form, or ``None`` when every one is neutral (the
    kernel then runs its variant without effect terms), for a run towards ``direction``: the
    wind offset is along increasing chainage (as a wind file), the kernel's along the run (+
    tailwind), so it changes sign for a train running back."""
    fx = train.effects
    wind_offset = fx.wind_offset_mps if direction is Direction.INCREASING else -fx.wind_offset_mps
    params = EffectParams(
        tunnel_extra_c_n_per_mps2=fx.tunnel_extra_c_n_per_mps2, wind_offset_mps=wind_offset,
        aux_per_traction_power=fx.aux_per_traction_power, regen_max_power_w=fx.regen_max_power_w,
        adhesion_max_force_n=fx.adhesion_max_force_n, eta_t_per_mps=fx.traction_efficiency_per_mps)
    neutral = EffectParams(0.0, 0.0, 0.0, np.inf, np.inf, 0.0)
    return None if params == neutral else params


@dataclass(frozen=True)
class StepSample:
    """One control period of :meth:`Simulator.advance`."""

    status: str                 # "running", "stopped" or "end_of_line"
    accel_mps2: float           # at the period's start
    power_w: float              # at the pantograph at the period's start (+ drawn)
    max_speed_mps: float        # the highest speed within the period (interpolated)
    lowest_limit_mps: float     # the lowest limit the head met within the period
    steps: int


@dataclass(frozen=True)
class DrivingForces:
    """The driving forces along a run (N, each >= 0), one value per row of the trajectory."""

    traction_n: np.ndarray
    electric_brake_n: np.ndarray
    pneumatic_brake_n: np.ndarray


class Simulator:
    """The longitudinal model of one train on one line (and wind), ready to integrate."""

    def __init__(self, line: Line, train: Train, wind: WindProfile | None = None, *,
                 dt_s: float = DEFAULT_DT_S, grid_step_m: float = 1.0, profile: TrackProfile | None = None):
        check_simulator_inputs(line, train, dt_s, grid_step_m)
        self.line = line
        self.train = train
        self.wind = wind
        self.dt_s = float(dt_s)
        if profile is None or profile.train_length_m != train.length_m or profile.cars != train.cars:
            profile = build_track_profile(line, train, wind, grid_step_m)
        self.profile = profile
        self.params = model_params(train)
        self.effects = effect_params(train, line.direction)

    @property
    def cells(self):
        return self.profile.cells

    def with_train(self, train: Train) -> Simulator:
        """Same line, wind and grid, another train (e.g. another mass); reuses the profile when the
        train's geometry is unchanged."""
        return Simulator(self.line, train, self.wind, dt_s=self.dt_s, grid_step_m=self.profile.step_m,
                         profile=self.profile)

    def forces(self, traj: Trajectory) -> DrivingForces:
        """The traction, electric and pneumatic braking force at each row of ``traj`` (its
        command held from the row on), by the engine's own formulas."""
        s, v, u = (np.ascontiguousarray(np.asarray(x, dtype=float)) for x in (traj.position_m, traj.speed_mps, traj.u))
        out = np.zeros((len(s), 3))
        kernel.forces_along(self.params, self.effects, self.profile.cells, s, v, u, out)
        return DrivingForces(out[:, 0], out[:, 1], out[:, 2])

    def _max_records(self, t_span_s: float, extra: int = 0) -> int:
        return int(np.ceil(t_span_s / self.dt_s)) + self.profile.n_cells + extra + 8

    # -- one trajectory -------------------------------------------------------------------------
    def run(self, driver: DriverInput, start_m: float, *, start_speed_mps: float = 0.0,
            start_time_s: float = 0.0, time_limit_s: float | None = None) -> Trajectory:
        t_limit = start_time_s + DEFAULT_TIME_LIMIT_S if time_limit_s is None else float(time_limit_s)
        check_steps(self.dt_s, start_time_s, t_limit)
        if isinstance(driver, SegmentCommand) and not math.isfinite(driver.start_m + driver.segment_length_m):
            raise InputError(SOURCE, "segment_length_m", f"the command's segments must be finite, got "
                                                         f"{driver.segment_length_m:g} m from {driver.start_m:g} m")
        if callable(driver) and not isinstance(driver, (SegmentCommand, SpeedTargetPolicy)):
            return self._run_python_policy(driver, start_m, start_speed_mps, start_time_s, t_limit)
        if isinstance(driver, SegmentCommand):
            drive = kernel.Drive(kernel.DRIVE_SEGMENTS, driver.u, float(driver.start_m), float(driver.segment_length_m),
                                 np.zeros(1), 1.0, -1.0, 1.0)
            extra = len(driver.u)
        elif isinstance(driver, SpeedTargetPolicy):
            target = np.interp(self.profile.position_m, driver.position_m, driver.speed_mps)
            drive = kernel.Drive(kernel.DRIVE_TARGET, np.zeros(1), 0.0, 1.0, target, float(self.profile.step_m),
                                 float(driver.u_min), float(driver.u_max))
            extra = 0
        else:
            raise TypeError(f"unsupported driver input {type(driver).__name__}")
        rec = kernel.new_record(self._max_records(t_limit - start_time_s, extra))
        x0 = np.zeros(kernel.N_STATE)
        x0[kernel.I_S], x0[kernel.I_V], x0[kernel.I_T] = start_m, start_speed_mps, start_time_s
        status, n, max_over, over_int, _, x = kernel.run(
            self.params, self.effects, self.profile.cells, drive, x0, self.dt_s, t_limit, self.line.length_m,
            np.inf, rec, _NO_CHECKPOINTS, np.zeros((0, 2)))
        return self._trajectory(rec, n, status, max_over, over_int, x)

    def _trajectory(self, rec: kernel.Record, n: int, status, max_over, over_int, x) -> Trajectory:
        return Trajectory(
            t_s=rec.t_s[:n].copy(), position_m=rec.position_m[:n].copy(), speed_mps=rec.speed_mps[:n].copy(),
            accel_mps2=rec.accel_mps2[:n].copy(), u=rec.u[:n].copy(), power_w=rec.power_w[:n].copy(),
            consumed_j=rec.consumed_j[:n].copy(), regenerated_j=rec.regenerated_j[:n].copy(),
            status=kernel.STATUS_NAMES[status], max_overspeed_mps=float(max_over),
            overspeed_integral_m=float(over_int), traction_work_j=float(x[kernel.I_W_TRACTION]),
            electric_brake_work_j=float(x[kernel.I_W_EBRAKE]), pneumatic_brake_work_j=float(x[kernel.I_W_PBRAKE]),
            resistance_work_j=float(x[kernel.I_W_RESIST]), weight_work_j=float(x[kernel.I_W_WEIGHT]),
        )

    # -- a driver outside the kernel: one control period at a time -------------------------------
    def new_state(self, position_m: float, speed_mps: float = 0.0, time_s: float = 0.0) -> np.ndarray:
        """A kernel state vector at (position, speed, time) with zero integrals, for :meth:`advance`."""
        x = np.zeros(kernel.N_STATE)
        x[kernel.I_S], x[kernel.I_V], x[kernel.I_T] = position_m, speed_mps, time_s
        return x

    def advance(self, state: np.ndarray, u: float, period_s: float) -> StepSample:
        """Hold ``u`` for ``period_s`` from ``state`` (updated in place) with the engine's
        event-aware steps: the path of drivers that decide outside the kernel (a Python policy, the
        simulated train node)."""
        out = np.zeros(5)
        status = kernel.advance(self.params, self.effects, self.profile.cells, float(np.clip(u, -1.0, 1.0)), state,
                                float(period_s), self.line.length_m + kernel.END_OF_LINE_OVERRUN_M, out)
        name = {kernel.STATUS_TIME_LIMIT: "running", kernel.STATUS_STOPPED: "stopped",
                kernel.STATUS_END_OF_LINE: "end_of_line"}[status]
        return StepSample(name, float(out[0]), float(out[1]), float(out[2]), float(out[3]), int(out[4]))

    def _run_python_policy(self, policy: Policy, s0, v0, t0, t_limit) -> Trajectory:
        x = self.new_state(s0, v0, t0)
        rows = []
        limit0 = float(self.profile.speed_limit_mps(s0))
        max_over = v0 - limit0
        over_int = 0.0
        status = kernel.STATUS_TIME_LIMIT
        while x[kernel.I_T] < t_limit - 1e-9:
            t = float(x[kernel.I_T])
            h = min(self.dt_s, t_limit - t)
            u = float(np.clip(policy(float(x[kernel.I_S]), float(x[kernel.I_V]), t), -1.0, 1.0))
            row = [t, x[kernel.I_S], x[kernel.I_V], 0.0, u, 0.0, x[kernel.I_E_CONS], x[kernel.I_E_REGEN]]
            sample = self.advance(x, u, h)
            row[3], row[5] = sample.accel_mps2, sample.power_w
            rows.append(row)
            over = sample.max_speed_mps - sample.lowest_limit_mps
            max_over = max(max_over, over)
            over_int += max(x[kernel.I_V] - sample.lowest_limit_mps, 0.0) * (x[kernel.I_T] - t)
            if sample.status == "stopped":
                status = kernel.STATUS_STOPPED
                break
            if sample.status == "end_of_line":
                status = kernel.STATUS_END_OF_LINE
                break
        last_u = rows[-1][4] if rows else 0.0
        rows.append([x[kernel.I_T], x[kernel.I_S], x[kernel.I_V], 0.0, last_u, self.params.aux_power_w,
                     x[kernel.I_E_CONS], x[kernel.I_E_REGEN]])
        arr = np.array(rows, dtype=float)
        rec = kernel.Record(*(np.ascontiguousarray(arr[:, j]) for j in range(arr.shape[1])))
        return self._trajectory(rec, len(rows), status, max_over, over_int, x)

    # -- a population of segment commands ----------------------------------------------------------
    def run_batch(self, u_batch: np.ndarray, *, segment_start_m: float, segment_length_m: float, start_m: float,
                  start_speed_mps: float = 0.0, start_time_s: float = 0.0,
                  time_limit_s: float | None = None, stop_at_m: float | None = None,
                  adapt_segments: int = 1, checkpoints_m=()) -> BatchResult:
        """Evaluate every row of ``u_batch`` (n_pop × n_segments) in one call, in parallel over
        numba's threads (``numba.set_num_threads`` sets how many).

        With ``stop_at_m``, the command of each run's last ``adapt_segments`` segments is offset
        (bisection) so the train stops there; ``BatchResult.commands`` holds the commands as run.
        ``checkpoints_m`` (sorted positions) get their passing times and speeds recorded."""
        u_batch = np.array(np.clip(np.asarray(u_batch, dtype=float), -1.0, 1.0), order="C")
        if u_batch.ndim != 2:
            raise ValueError("u_batch must be a 2-D array (n_pop, n_segments)")
        t_limit = start_time_s + DEFAULT_TIME_LIMIT_S if time_limit_s is None else float(time_limit_s)
        check_steps(self.dt_s, start_time_s, t_limit)
        if not (math.isfinite(segment_start_m) and math.isfinite(segment_length_m) and segment_length_m > 0):
            raise InputError(SOURCE, "segment_length_m", f"must be finite and > 0, got {segment_length_m:g} m")
        out = kernel.new_batch_out(u_batch.shape[0])
        cp_pos = np.asarray(checkpoints_m, dtype=float).reshape(-1)
        cp_out = np.full((u_batch.shape[0], len(cp_pos), 2), np.nan)
        kernel.run_batch(self.params, self.effects, self.profile.cells, u_batch, float(segment_start_m),
                         float(segment_length_m), float(start_m), float(start_speed_mps), float(start_time_s),
                         self.dt_s, t_limit, self.line.length_m, np.inf if stop_at_m is None else float(stop_at_m),
                         int(adapt_segments), cp_pos, out, cp_out)
        return BatchResult(status=out.status.astype(int), arrival_time_s=out.t_s, final_position_m=out.position_m,
                           final_speed_mps=out.speed_mps, max_overspeed_mps=out.max_overspeed_mps,
                           overspeed_integral_m=out.overspeed_integral_m, consumed_j=out.consumed_j,
                           regenerated_j=out.regenerated_j, commands=u_batch, checkpoint_time_s=cp_out[:, :, 0],
                           checkpoint_speed_mps=cp_out[:, :, 1], steps=out.steps)

"""On time with a known probability: a Monte Carlo of a plan under the calibration's uncertainty
and a driver model, and the least-energy plan that is on time with a given probability.

    draws = draw(ParameterUncertainty.load("report.json"), problem.sim.train, 500, seed=1)
    mc = monte_carlo(problem, plan.u, draws, plan_trajectory=plan.trajectory)
    mc.on_time_probability                         # the share of draws on time
    found = optimize_on_time(problem, settings, draws, 0.95)   # the chance constraint

**What each draw runs** (:func:`monte_carlo`): the plan's segment command, executed by the drawn
train (:class:`~train_advisory.planning.uncertainty.Draws`) on the batch engine — one
``run_batch`` of one row per draw (the engine takes one train per call) — as a driver with the
draw's reaction delay ``d`` drives it:

- a train standing at the start departs ``d`` late, and every change of command is applied ``d``
  after the plan's run passes the point where it changes (the command at position ``x`` is the
  plan's at the position the plan's run held ``d`` seconds before it reached ``x``), on a grid of
  ``GRID_M`` (10 m);
- the last ``stop_adaptation_m`` of the command are offset so the train stops at the platform (the
  batch engine's stop adaptation, as the optimiser's; a driver stops by sight);
- the driver's speed band is not simulated: within its band the
  :class:`~train_advisory.sim.driver.AdviceFollower` applies the advised command unchanged, which is
  what runs here; a drawn train that drifts further from the plan's speed is not corrected
  (:func:`follow_plan` runs the follower itself, band and all, for one draw: slower, a check);
- each run may go on until ``LATE_LIMIT_S`` after the scheduled arrival (a run still going then
  is late).

**On time** is the project's punctuality (:meth:`JourneyProblem.residuals`): arrival within the
arrival tolerance of the scheduled time, stopped (under the final-speed tolerance) within the
position tolerance of the destination, every timing window met; the speed limit is not part of it
(:attr:`OnTimeResult.overspeed_share` says how many draws went over).

**The chance constraint** (:func:`optimize_on_time`): the deterministic plan first; when its
probability is under the target, the time reserve (``JourneyProblem.time_reserve_s``: the search
aims that much before the schedule, and the optimiser places the extra speed where it costs
least) is stepped by the quantiles of the last Monte Carlo: the least shift of the drawn arrivals
that puts the target share of them within the tolerance, the same draws every step (common random
numbers), each step an :func:`~train_advisory.planning.optimizer.optimize`. The reserve stays
under the arrival tolerance (a plan aimed earlier would not be on time itself); a target the
draws' spread cannot meet within it is reported, not forced.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from train_advisory.planning.optimizer import OptimizationResult, OptimizerSettings, optimize
from train_advisory.planning.problem import JourneyProblem
from train_advisory.planning.uncertainty import Draws, DriverModel, ParameterUncertainty, draw
from train_advisory.sim.driver import AdviceFollower
from train_advisory.sim.simulator import Trajectory
from train_advisory.units import J_PER_KWH

GRID_M = 10.0              # the delayed command's grid
LATE_LIMIT_S = 120.0       # a drawn run is followed this long past the scheduled arrival
RESERVE_MARGIN_S = 0.05    # a reserve step goes this far past the quantile it aims at
MAX_RESERVE_SHARE = 0.98   # of the arrival tolerance: the largest reserve tried
DEFAULT_DRAWS = 500


@dataclass(frozen=True)
class Quantiles:
    p05: float
    p50: float
    p95: float

    @staticmethod
    def of(x: np.ndarray) -> Quantiles:
        q = np.quantile(x, [0.05, 0.5, 0.95]) if len(x) else np.full(3, np.nan)
        return Quantiles(float(q[0]), float(q[1]), float(q[2]))

    def as_dict(self, digits: int = 3) -> dict:
        return {"p05": round(self.p05, digits), "p50": round(self.p50, digits), "p95": round(self.p95, digits)}


@dataclass(frozen=True)
class OnTimeResult:
    """A plan's Monte Carlo: per draw (arrays of length ``draws``) and the summaries."""

    on_time: np.ndarray                # bool: the draw is on time (module docstring)
    arrival_error_s: np.ndarray        # arrival minus the scheduled arrival (at the run's end)
    final_position_error_m: np.ndarray
    final_speed_mps: np.ndarray
    energy_kwh: np.ndarray
    overspeed: np.ndarray              # bool: over the speed limit by more than the tolerance
    stopped_in_place: np.ndarray       # bool: on time but for the arrival time (position, speed, windows)
    wall_s: float

    @property
    def draws(self) -> int:
        return len(self.on_time)

    @property
    def on_time_probability(self) -> float:
        return float(np.mean(self.on_time))

    @property
    def arrival_error_quantiles_s(self) -> Quantiles:
        return Quantiles.of(self.arrival_error_s)

    @property
    def energy_mean_kwh(self) -> float:
        return float(np.mean(self.energy_kwh))

    @property
    def energy_quantiles_kwh(self) -> Quantiles:
        return Quantiles.of(self.energy_kwh)

    @property
    def overspeed_share(self) -> float:
        return float(np.mean(self.overspeed))

    def summary(self) -> dict:
        """The figures ``plan.json`` and the replanner's diagnostics carry."""
        return {"on_time_probability": round(self.on_time_probability, 4), "on_time_draws": self.draws,
                "on_time_arrival_error_s": self.arrival_error_quantiles_s.as_dict(),
                "on_time_energy_kwh": {"mean": round(self.energy_mean_kwh, 3),
                                       **self.energy_quantiles_kwh.as_dict()},
                "on_time_overspeed_share": round(self.overspeed_share, 4),
                "on_time_wall_s": round(self.wall_s, 3)}


def delayed_command(problem: JourneyProblem, u: np.ndarray, trajectory: Trajectory, delay_s: float,
                    grid_m: float = GRID_M) -> np.ndarray:
    """The plan's command ``u`` (on the problem's segments) as a driver ``delay_s`` late applies
    it, on a grid of ``grid_m`` from ``problem.segment_start_m`` to the destination: at each grid
    cell's centre, the command of the position the plan's ``trajectory`` held ``delay_s`` before
    it got there (the command the driver was shown then)."""
    return _DelayMap(problem, trajectory, grid_m).command(np.asarray(u, dtype=float), delay_s)


class _DelayMap:
    """The plan's run as a map from the grid's cells to their passing times, built once a plan."""

    def __init__(self, problem: JourneyProblem, trajectory: Trajectory, grid_m: float):
        n = int(math.ceil((problem.destination_m - problem.segment_start_m) / grid_m - 1e-9))
        x = problem.segment_start_m + (np.arange(n) + 0.5) * grid_m
        self.pos, order = np.unique(trajectory.position_m, return_index=True)
        self.t_plan = trajectory.t_s[order]
        self.t_at = np.interp(x, self.pos, self.t_plan)
        self.origin_m, self.segment_m = problem.segment_start_m, problem.segment_length_m
        self.plain = np.floor((x - self.origin_m) / self.segment_m).astype(int)

    def command(self, u: np.ndarray, delay_s: float) -> np.ndarray:
        if delay_s == 0.0:
            k = self.plain
        else:
            seen_at = np.interp(self.t_at - delay_s, self.t_plan, self.pos)
            k = np.floor((seen_at - self.origin_m) / self.segment_m).astype(int)
        return u[np.clip(k, 0, len(u) - 1)]


def monte_carlo(problem: JourneyProblem, u: np.ndarray, draws: Draws, *,
                plan_trajectory: Trajectory | None = None) -> OnTimeResult:
    """Run the plan's command ``u`` (on ``problem``'s segments) with every draw (module
    docstring); ``plan_trajectory`` is the plan's own run (simulated when not given). Costs one
    trajectory and its stop adaptation per draw: about 1-3 ms a draw on the default journey."""
    t0 = time.perf_counter()
    u = np.asarray(u, dtype=float)
    if len(u) != problem.n_segments:
        raise ValueError(f"the command has {len(u)} segments, the problem {problem.n_segments}")
    traj = plan_trajectory if plan_trajectory is not None else problem.simulate(u)
    n_adapt = max(1, int(math.ceil(problem.stop_adaptation_m / GRID_M)))
    departs = problem.start_speed_mps <= 0.0
    limit = problem.arrival_time_s + LATE_LIMIT_S
    checkpoints = [w.position_m for w in problem.timing_points]
    tol = problem.tolerances
    n = draws.n
    out = {k: np.zeros(n) for k in ("t", "s", "v", "e", "over")}
    on_time = np.zeros(n, bool)
    in_place = np.zeros(n, bool)
    delays = _DelayMap(problem, traj, GRID_M)
    for i in range(n):
        delay = float(draws.reaction_delay_s[i])
        cmd = delays.command(u, delay)
        sim = problem.sim.with_train(draws.train(i))
        b = sim.run_batch(cmd[None, :], segment_start_m=problem.segment_start_m, segment_length_m=GRID_M,
                          start_m=problem.start_m, start_speed_mps=problem.start_speed_mps,
                          start_time_s=problem.start_time_s + (delay if departs else 0.0), time_limit_s=limit,
                          stop_at_m=problem.destination_m, adapt_segments=min(n_adapt, len(cmd) - 1) or 1,
                          checkpoints_m=checkpoints)
        t, s, v = float(b.arrival_time_s[0]), float(b.final_position_m[0]), float(b.final_speed_mps[0])
        r = problem.residuals(t, s, v, 0.0, b.checkpoint_time_s[0], b.checkpoint_speed_mps[0])
        on_time[i] = r.feasible
        in_place[i] = (abs(r.final_position_error_m) <= tol.final_position_m
                       and r.final_speed_mps <= tol.final_speed_mps
                       and r.timing_window_error_s <= 0.0 and r.timing_window_speed_error_mps <= 0.0)
        out["t"][i], out["s"][i], out["v"][i] = r.arrival_time_error_s, r.final_position_error_m, v
        out["e"][i] = float(b.net_energy_j[0]) / J_PER_KWH
        out["over"][i] = float(b.max_overspeed_mps[0])
    return OnTimeResult(on_time=on_time, arrival_error_s=out["t"], final_position_error_m=out["s"],
                        final_speed_mps=out["v"], energy_kwh=out["e"], overspeed=out["over"] > tol.overspeed_mps,
                        stopped_in_place=in_place, wall_s=time.perf_counter() - t0)


def plan_on_time_probability(problem: JourneyProblem, plan, uncertainty: ParameterUncertainty, *,
                             draws: int = DEFAULT_DRAWS, seed: int = 0,
                             driver: DriverModel = DriverModel()) -> OnTimeResult:
    """The on-time probability of an installed ``plan`` (a :class:`~train_advisory.planning.plan.Plan`
    made for ``problem``, e.g. a replan's from the current state) under ``uncertainty`` and
    ``driver``: ``draws`` draws around ``problem.sim.train`` from ``seed``. For the replanner,
    after a plan is installed (in a worker: it does not touch the plan).

    Cost: one trajectory of the rest of the journey per draw, on the calling thread (the engine's
    ``nogil`` code: other threads run meanwhile); about 1-3 ms a draw from the origin of the
    default journey (measured on the project's 2-core machine: 500 draws about 0.5-1.5 s), less
    as the journey goes on. ``OnTimeResult.summary()`` is what to publish."""
    found = draw(uncertainty, problem.sim.train, draws, seed=seed, driver=driver)
    return monte_carlo(problem, plan.u, found, plan_trajectory=plan.trajectory)


def follow_plan(problem: JourneyProblem, u: np.ndarray, trajectory: Trajectory, draws: Draws, i: int,
                period_s: float = 0.5) -> Trajectory:
    """Draw ``i`` driven by the :class:`~train_advisory.sim.driver.AdviceFollower` itself, in
    closed loop (the Python-policy path of the simulator, every ``period_s``): shown, at each
    instant, the plan's command and speed at the train's position, it acts with the draw's delay
    and corrects the speed outside the driver model's band. The check of :func:`monte_carlo`'s
    open loop; about 40 ms a draw on the default journey (20 us a step), too slow for 500."""
    from train_advisory.planning.plan import Plan

    plan = Plan.from_command(problem, u, trajectory)
    delay = float(draws.reaction_delay_s[i])
    follower = AdviceFollower(delay, draws.driver.speed_band_mps)
    sim = problem.sim.with_train(draws.train(i))
    depart_s = problem.start_time_s + (delay if problem.start_speed_mps <= 0.0 else 0.0)
    follower.show(depart_s - delay, plan.u_at(problem.start_m), plan.speed_at(problem.start_m))

    def policy(s, v, t):
        follower.show(t, plan.u_at(s), plan.speed_at(s))
        u_now = follower.command(t, v)
        return plan.u_at(s) if u_now is None else u_now

    return sim.run(policy, problem.start_m, start_speed_mps=problem.start_speed_mps, start_time_s=depart_s,
                   time_limit_s=problem.arrival_time_s + LATE_LIMIT_S)


@dataclass(frozen=True)
class ReserveStep:
    """One plan of the chance-constrained search: its reserve, energy and on-time probability."""

    time_reserve_s: float
    energy_kwh: float
    on_time_probability: float


@dataclass(frozen=True)
class OnTimePlan:
    """The least-energy plan found whose Monte-Carlo on-time probability is at least ``target``
    (``met``), or the most punctual tried when none is; the deterministic plan beside it."""

    target: float
    met: bool
    problem: JourneyProblem             # with the chosen time reserve
    result: OptimizationResult
    on_time: OnTimeResult
    deterministic: OptimizationResult   # the plan without the chance constraint (the problem as given)
    deterministic_on_time: OnTimeResult
    steps: tuple[ReserveStep, ...]
    reason: str = ""                    # why the target was not met

    @property
    def time_reserve_s(self) -> float:
        return self.problem.time_reserve_s

    @property
    def reserve_cost_kwh(self) -> float:
        return self.result.energy_kwh - self.deterministic.energy_kwh

    @property
    def reserve_cost_pct(self) -> float:
        return 100.0 * self.reserve_cost_kwh / abs(self.deterministic.energy_kwh)


def reserve_step(mc: OnTimeResult, tolerance_s: float, target: float, room_s: float) -> float | None:
    """The least shift ``s`` in [0, ``room_s``] of the drawn arrivals (earlier) that puts at least
    ``target`` of the draws on time (those stopped in place whose arrival error minus ``s`` is
    within ``tolerance_s``), plus a margin; None when no shift in that range does."""
    e = mc.arrival_error_s[mc.stopped_in_place]
    need = int(math.ceil(target * mc.draws - 1e-9))
    if len(e) < need:
        return None
    candidates = np.concatenate([[0.0], e - tolerance_s + RESERVE_MARGIN_S])
    candidates = np.sort(candidates[(candidates >= 0.0) & (candidates <= room_s)])
    for s in candidates:
        if np.count_nonzero(np.abs(e - s) <= tolerance_s) >= need:
            return float(s)
    return None


def optimize_on_time(problem: JourneyProblem, settings: OptimizerSettings, draws: Draws, target: float, *,
                     executor=None, max_steps: int = 4, deterministic: OptimizationResult | None = None,
                     progress: Callable[[ReserveStep], None] | None = None) -> OnTimePlan:
    """The least-energy driveable plan whose on-time probability under ``draws`` is at least
    ``target`` (module docstring): at most ``max_steps`` reserves after the deterministic plan
    (``deterministic``, optimised here when not given). The deterministic plan is the problem as
    given, with its own ``time_reserve_s`` (0 offline)."""
    if not 0.0 < target < 1.0:
        raise ValueError(f"the target probability must be in (0, 1), got {target!r}")
    det = deterministic if deterministic is not None else optimize(problem, settings, executor=executor)
    det_mc = monte_carlo(problem, det.u, draws, plan_trajectory=det.trajectory)
    tol = problem.tolerances.arrival_time_s
    r_max = MAX_RESERVE_SHARE * min(tol, problem.running_time_s)
    steps = [ReserveStep(problem.time_reserve_s, det.energy_kwh, det_mc.on_time_probability)]
    if progress:
        progress(steps[-1])
    best = (problem, det, det_mc)
    if det_mc.on_time_probability >= target:
        return OnTimePlan(target, True, problem, det, det_mc, det, det_mc, tuple(steps))
    current, mc = problem, det_mc
    reason = ""
    for _ in range(max_steps):
        shift = reserve_step(mc, tol, target, r_max - current.time_reserve_s)
        if shift is None or shift <= 0.0:
            reason = (f"no reserve under {r_max:.2f} s puts {100 * target:g} % of the draws within the "
                      f"±{tol:g} s arrival tolerance (with {current.time_reserve_s:.2f} s: "
                      f"{100 * mc.on_time_probability:.1f} %, arrival error "
                      f"{mc.arrival_error_quantiles_s.p05:+.1f} to {mc.arrival_error_quantiles_s.p95:+.1f} s "
                      f"for 90 % of the draws)")
            break
        reserve = min(current.time_reserve_s + shift, r_max)
        current = dataclasses.replace(problem, time_reserve_s=reserve)
        res = optimize(current, settings, executor=executor)
        mc = monte_carlo(current, res.u, draws, plan_trajectory=res.trajectory)
        steps.append(ReserveStep(reserve, res.energy_kwh, mc.on_time_probability))
        if progress:
            progress(steps[-1])
        if mc.on_time_probability > best[2].on_time_probability or mc.on_time_probability >= target:
            best = (current, res, mc)
        if mc.on_time_probability >= target:
            return OnTimePlan(target, True, current, res, mc, det, det_mc, tuple(steps))
    else:
        reason = f"not met after {max_steps} reserves"
    return OnTimePlan(target, False, best[0], best[1], best[2], det, det_mc, tuple(steps), reason)

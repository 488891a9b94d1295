"""Replanning from the current state: what the onboard replanner calls about once a second.

Given the train's (position, speed, time) and the scheduled arrival, the rest of the journey is
optimised again, warm-started from the previous plan (its commands for the segments still ahead;
the segment grid is the journey's, so boundaries do not move), within a wall-clock budget. The
result is always checked by simulation before it is returned: a plan over the speed limit is
never returned. When the train can no longer arrive on time, the fastest plan is returned with
status ``infeasible`` and the reason.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from enum import StrEnum
from typing import NamedTuple

import numpy as np

from train_advisory.errors import InputError
from train_advisory.planning.drive_rule import DriveabilityRule
from train_advisory.planning.feasible_start import feasible_start
from train_advisory.planning.minimum_time import minimum_time_run
from train_advisory.planning.optimizer import OptimizerSettings, SearchStage, optimize
from train_advisory.planning.plan import Plan
from train_advisory.planning.problem import JourneyProblem
from train_advisory.sim.simulator import Trajectory

# a short search around the warm start: the previous plan is already near the optimum, and
# driveable: its phase switching points and levels are what is searched (no free CMA-ES stages,
# which would break the phases up again)
REPLAN_SETTINGS = OptimizerSettings(stages=(), tol_sigma=1e-3, driveability=DriveabilityRule(), phase_iterations=60)
# the free search, for settings without a driveability rule
FREE_REPLAN_STAGES = (SearchStage(10, 0.03, False, 60), SearchStage(2, 0.015, True, 60))


PUNCTUALITY_MISSED = "the plan misses a punctuality tolerance"   # a degraded result's reason
# the share of a replan's budget the warm search may take (the rest: building and checking the plan)
SEARCH_SHARE = 0.85


class PlanStatus(StrEnum):
    """The status of a plan, of a replan's result and of the advice (values as on the wire)."""

    OK = "ok"
    DEGRADED = "degraded"      # returned, but over budget or not re-optimised; or the last valid plan kept
    STALE = "stale"            # advice only: the train state is too old to advise on
    INFEASIBLE = "infeasible"  # cannot meet the schedule; the returned plan is the fastest one
    NONE = "none"              # no plan yet


@dataclass(frozen=True)
class ReplanResult:
    status: PlanStatus
    plan: Plan | None
    reason: str
    wall_s: float
    evaluations: int
    warm_start_used: bool


def _warm_start(problem: JourneyProblem, previous: Plan) -> np.ndarray:
    """The previous plan's command on the new problem's segments (same grid, fewer segments)."""
    mids = 0.5 * (problem.segment_bounds_m()[:-1] + problem.segment_bounds_m()[1:])
    return np.array([previous.u_at(m) for m in mids])


class OngoingPhase(NamedTuple):
    kind: str           # the phase's kind (planning/drive_rule.py KINDS)
    elapsed_s: float    # how long it has been driven


class ContinuationRun(NamedTuple):
    u: np.ndarray              # the command as run (its stop adapted)
    trajectory: Trajectory


def continuation_run(problem: JourneyProblem, u: np.ndarray) -> ContinuationRun:
    """The previous plan's continuation ``u`` as the driver goes on with it: its stop moved to the
    destination over the last segments (as every planned run's is: from another state the plan's
    own stop lands metres off), run until the schedule's tolerance is up (a continuation a second
    or two late is still on time)."""
    limit = problem.arrival_time_s + problem.tolerances.arrival_time_s
    batch = problem.sim.run_batch(np.asarray(u, dtype=float)[None, :], segment_start_m=problem.segment_start_m,
                                  segment_length_m=problem.segment_length_m, start_m=problem.start_m,
                                  start_speed_mps=problem.start_speed_mps, start_time_s=problem.start_time_s,
                                  time_limit_s=limit, stop_at_m=problem.destination_m,
                                  adapt_segments=problem.adapt_segments)
    adapted = batch.commands[0].copy()
    return ContinuationRun(adapted, problem.simulate(adapted, time_limit_s=limit))


def ongoing_phase(previous: Plan, position_m: float) -> OngoingPhase | None:
    """The previous plan's phase at ``position_m`` and how long it has been driven there (its
    planned time at the position less its planned start): the phase the driver is in when a
    replan starts (the command's phase: a neutral section's coasting is the line's). None when the
    plan has no phases there."""
    for p in previous.command_phases or previous.phases:
        if p.start_m - 1e-6 <= position_m < p.end_m:
            return OngoingPhase(p.kind, max(previous.time_at(position_m) - p.start_s, 0.0))
    return None


def replan(problem: JourneyProblem, previous: Plan | None = None, *, budget_s: float = 1.0,
           settings: OptimizerSettings = REPLAN_SETTINGS, executor=None) -> ReplanResult:
    """Optimise ``problem`` (built from the current state) within ``budget_s`` seconds.

    With a previous plan, the driveability rule judges the rest of the journey with the phase the
    driver is in counted whole (:meth:`DriveabilityRule.continuing`): without that, the phase in
    progress looks short and the changes per minute many over the few minutes left, the previous
    plan's own continuation fails the rule, and the search merges it into a worse plan."""
    t0 = time.perf_counter()
    tol = problem.tolerances
    evaluations = 0
    u_best, warm, kept, kept_u = None, False, None, None
    ongoing = ongoing_phase(previous, problem.start_m) if previous is not None else None
    if ongoing is not None and settings.driveability is not None:
        settings = dataclasses.replace(settings, driveability=settings.driveability.continuing(*ongoing))

    def budgeted(seconds):
        stages = settings.stages if settings.stages or settings.driveability is not None else FREE_REPLAN_STAGES
        return dataclasses.replace(settings, stages=stages, time_budget_s=max(seconds, 0.0))

    continuation = _warm_start(problem, previous) if previous is not None else None
    if continuation is not None:
        # the previous plan from here, judged first (one run): on time within the schedule's
        # tolerance, it is the plan the search must beat, and the search gets what is left of the
        # budget; if the train drifted, the augmented Lagrangian pulls it back
        kept_u, kept = continuation_run(problem, continuation)
        kept_on_time = problem.trajectory_residuals(kept).feasible
        result = optimize(problem, budgeted(SEARCH_SHARE * budget_s - (time.perf_counter() - t0)),
                          executor=executor, start_u=kept_u)
        evaluations += result.evaluations
        if kept_on_time and (not result.residuals.feasible or previous_is_better(
                kept.net_energy_j, kept.arrival_time_s if kept.status == "stopped" else math.inf,
                result.trajectory.net_energy_j, problem.aim_arrival_s)):
            # the plan the driver follows is still on time (within the schedule's tolerance, if not
            # the reserve) and the search found nothing better in its time (a loaded computer), or
            # something worse (a phase merged under the rule): it goes on
            u_best, warm = kept_u, True
        elif result.residuals.feasible:
            u_best, warm = result.u, True
    elif previous is None:
        # a first plan: the optimiser's own start (the reference's phases under a driveability
        # rule; a given start would skip them, and the plan costs about 1 % more on the default
        # journey), the timetable start made only if the reference's phases give no plan
        try:
            result = optimize(problem, budgeted(SEARCH_SHARE * budget_s), executor=executor, start_when_needed=True)
        except InputError:
            result = None   # the schedule cannot be met: the fallback says why and gives the fastest plan
        if result is not None:
            evaluations += result.evaluations
            if result.residuals.feasible:
                u_best = result.u
    if u_best is None:
        # the fallback: timetable driving from here (feasible by construction), and for a train
        # late (early) on the previous plan, that plan with a power (coasting) phase first
        # (:func:`catch_up_start`: the phase search keeps a plan's kinds, so it cannot add the
        # phase a catch-up needs); the cheaper of the two is searched with what is left
        try:
            start = feasible_start(problem)
        except InputError as exc:
            fastest = minimum_time_run(problem.sim, problem.start_m, problem.destination_m)
            traj = problem.sim.run(_as_target(fastest), problem.start_m, start_speed_mps=problem.start_speed_mps,
                                   start_time_s=problem.start_time_s)
            plan = _plan_from_trajectory(problem, traj)
            return ReplanResult(PlanStatus.INFEASIBLE, plan if plan.residuals.max_overspeed_mps <= tol.overspeed_mps
                                else None, f"cannot arrive on time: {exc.problem}", time.perf_counter() - t0,
                                evaluations, False)
        u_best = start.u
        if continuation is not None and settings.driveability is not None:
            catch_up = catch_up_start(problem, continuation, settings.driveability, executor)
            if catch_up is not None and problem.simulate(catch_up).net_energy_j < start.trajectory.net_energy_j:
                u_best = catch_up
        remaining = budget_s - (time.perf_counter() - t0)
        if remaining > 0.05:
            result = optimize(problem, budgeted(remaining), executor=executor, start_u=u_best)
            evaluations += result.evaluations
            if result.residuals.feasible:
                u_best = result.u
    plan = Plan.from_command(problem, u_best, kept if u_best is kept_u else None)
    wall = time.perf_counter() - t0
    if plan.residuals.max_overspeed_mps > tol.overspeed_mps:
        return ReplanResult(PlanStatus.DEGRADED, None, "the replanned command exceeds the speed limit; not returned",
                            wall, evaluations, warm)
    if not plan.residuals.feasible:
        return ReplanResult(PlanStatus.DEGRADED, plan, PUNCTUALITY_MISSED, wall, evaluations, warm)
    if wall > budget_s * 1.1:
        how = "" if warm or previous is None else " (the warm search found no plan on time: the fallback ran)"
        return ReplanResult(PlanStatus.DEGRADED, plan,
                            f"replan took {wall:.2f} s, over its {budget_s:.2f} s budget{how}", wall, evaluations, warm)
    return ReplanResult(PlanStatus.OK, plan, "", wall, evaluations, warm)


# how much more a searched plan may cost than the previous plan's continuation, when the
# continuation no longer keeps the time reserve, before the continuation is kept (J; 1 kWh)
RESERVE_WORTH_J = 3.6e6


def previous_is_better(previous_energy_j: float, previous_arrival_s: float, searched_energy_j: float,
                       aim_arrival_s: float) -> bool:
    """Whether the previous plan's continuation (on time, energy and arrival as given) beats a
    searched plan of ``searched_energy_j``: when it is no dearer and keeps the aimed arrival, or
    when the searched plan costs more than :data:`RESERVE_WORTH_J` above it (winning the time
    reserve back is worth that much, not more: the search merged a phase, or wandered)."""
    if previous_arrival_s <= aim_arrival_s + 0.05:
        return previous_energy_j <= searched_energy_j
    return searched_energy_j > previous_energy_j + RESERVE_WORTH_J


CATCH_UP_SEGMENTS = (1, 2, 3, 4, 6, 8, 11, 16, 22, 32, 45, 64)   # the lengths of first phase tried


def catch_up_start(problem: JourneyProblem, u: np.ndarray, rule: DriveabilityRule,
                   executor=None) -> np.ndarray | None:
    """Command ``u`` (a previous plan's continuation, which misses the arrival) with its first
    ``k`` segments at full power when it arrives late, or coasting when early: of the lengths in
    :data:`CATCH_UP_SEGMENTS`, the run of least energy that meets the problem's constraints and the
    driveability ``rule``. One batch of runs, then one recorded run per candidate checked against
    the rule, cheapest first. None when none does (or ``u`` is not late or early)."""
    from train_advisory.planning.executors import KernelThreads
    from train_advisory.planning.phases import assess, phases_of
    executor = executor or KernelThreads()
    u = np.asarray(u, dtype=float)
    r, tol = problem.trajectory_residuals(problem.simulate(u)), problem.tolerances
    # late: arrives after the tolerance, or is still short of the stop when the run's time is up
    late = r.arrival_time_error_s > tol.arrival_time_s or r.final_position_error_m < -tol.final_position_m
    if not late and r.arrival_time_error_s >= -tol.arrival_time_s:
        return None
    level = 1.0 if late else 0.0
    ks = [k for k in CATCH_UP_SEGMENTS if k < len(u)]
    if not ks:
        return None
    U = np.repeat(u[None, :], len(ks), axis=0)
    for row, k in zip(U, ks):
        row[:k] = level
    res = executor.evaluate(problem, U)
    feasible = np.all(problem.constraint_values(res) <= 0.0, axis=1)
    energy = problem.energy_kwh(res)
    for i in np.argsort(np.where(feasible, energy, np.inf)):
        if not feasible[i]:
            break
        if assess(phases_of(problem, res.commands[i]), rule).meets_rule:
            return res.commands[i].copy()
    return None


def _as_target(fastest):
    from train_advisory.sim.simulator import SpeedTargetPolicy
    return SpeedTargetPolicy(fastest.ceiling_position_m, fastest.ceiling_speed_mps)


def _plan_from_trajectory(problem: JourneyProblem, traj) -> Plan:
    """A plan whose per-segment command is the mean command the trajectory used on each segment."""
    bounds = problem.segment_bounds_m()
    idx = np.clip(np.searchsorted(bounds, traj.position_m, side="right") - 1, 0, len(bounds) - 2)
    sums = np.bincount(idx, weights=traj.u, minlength=len(bounds) - 1)
    counts = np.maximum(np.bincount(idx, minlength=len(bounds) - 1), 1)
    return Plan.from_command(problem, sums / counts, traj)

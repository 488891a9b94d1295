"""The CMA-ES optimiser: constraints, savings, its gap to the reference, replanning (the reference
itself: tests/planning/test_reference.py)."""

import dataclasses

import numpy as np
import pytest

from train_advisory.errors import InputError
from train_advisory.io import resources as bundled
from train_advisory.onboard.replan import PlanStatus, _warm_start, catch_up_start, ongoing_phase, replan
from train_advisory.planning.drive_rule import DriveabilityRule, check_rule
from train_advisory.planning.feasible_start import feasible_start
from train_advisory.planning.gap import certify, gap_pct
from train_advisory.planning.optimizer import OptimizerSettings, SearchStage, optimize
from train_advisory.planning.phases import DrivePhase, assess, phases_of
from train_advisory.planning.plan import Plan
from train_advisory.planning.problem import JourneyProblem
from train_advisory.planning.reference import GRIDS
from train_advisory.planning.timetable import timetable_run

SETTINGS = OptimizerSettings.load(bundled.config_dir() / "optimizer.yaml")
TTO = bundled.config_dir() / "ttobench"


@pytest.fixture(scope="module")
def default_plan(bundled):
    problem = JourneyProblem(bundled["sim"], bundled["origin_m"], bundled["destination_m"],
                             bundled["journey"].scheduled_running_time_s)
    return problem, optimize(problem, SETTINGS)


def test_default_journey_plan_meets_every_constraint(default_plan):
    problem, result = default_plan
    traj = problem.simulate(result.u)
    assert abs(traj.arrival_time_s - problem.arrival_time_s) <= 5.0
    assert abs(traj.final_position_m - problem.destination_m) <= 10.0
    assert traj.final_speed_mps < 0.5
    limit = problem.sim.profile.speed_limit_mps(traj.position_m)
    assert np.max(traj.speed_mps - limit) <= 0.5 / 3.6
    assert result.residuals.feasible and traj.status == "stopped"


def test_default_journey_plan_saves_energy_over_the_baseline(default_plan, bundled):
    problem, result = default_plan
    base = timetable_run(bundled["sim"], problem.start_m, problem.destination_m, problem.running_time_s)
    assert result.energy_kwh < 0.95 * base.trajectory.net_energy_j / 3.6e6
    assert result.energy_kwh < result.start_energy_kwh


GAP_PCT = 1.0  # stated gap of CMA-ES to the DP reference on the small journey


def test_cma_es_is_within_the_stated_gap_of_the_reference(small_journey):
    # the free command: the reference's decision space (a driveable plan costs more, tests/planning/test_phases.py)
    result = optimize(small_journey, dataclasses.replace(SETTINGS, driveability=None))
    cert = certify(small_journey, GRIDS["fine"])
    assert result.residuals.feasible
    gap = gap_pct(result.trajectory.net_energy_j, cert)
    assert gap <= GAP_PCT, gap
    assert abs(cert.reference.running_time_s - small_journey.running_time_s) < 1.0


def test_replan_from_mid_journey_continues_the_plan(default_plan):
    problem, result = default_plan
    plan = Plan.from_command(problem, result.u, result.trajectory)
    traj = result.trajectory
    i = int(np.searchsorted(traj.position_m, 100_000.0))
    state = JourneyProblem(problem.sim, traj.position_m[i], problem.destination_m, problem.arrival_time_s,
                           start_speed_mps=traj.speed_mps[i] * 0.98, start_time_s=traj.t_s[i] + 3.0,
                           segment_origin_m=problem.segment_origin_m)
    res = replan(state, plan, budget_s=1.0)
    assert res.status == PlanStatus.OK and res.warm_start_used
    new = res.plan
    assert new.residuals.feasible
    assert abs(new.trajectory.arrival_time_s - problem.arrival_time_s) <= 5.0
    assert new.residuals.max_overspeed_mps <= 0.5 / 3.6
    # the same segment grid, and close to the previous plan on the segments ahead
    assert np.all(np.isin(np.round(new.start_m[1:], 6), np.round(plan.start_m, 6)))
    previous_u = np.array([plan.u_at(m) for m in 0.5 * (new.start_m + new.end_m)])
    assert np.mean(np.abs(new.u - previous_u)) < 0.2


def _state_on(problem, result, fraction, late_s, speed_change_mps):
    """The rest of the default journey from ``fraction`` of the way along the plan, ``late_s``
    behind it and ``speed_change_mps`` off its speed."""
    traj = result.trajectory
    i = int(np.searchsorted(traj.position_m, problem.start_m + fraction * (problem.destination_m - problem.start_m)))
    return JourneyProblem(problem.sim, traj.position_m[i], problem.destination_m, problem.arrival_time_s,
                          start_speed_mps=traj.speed_mps[i] + speed_change_mps, start_time_s=traj.t_s[i] + late_s,
                          segment_origin_m=problem.segment_origin_m)


def test_the_phase_in_progress_is_the_previous_plans_and_began_before(default_plan):
    problem, result = default_plan
    plan = Plan.from_command(problem, result.u, result.trajectory)
    p = plan.phases[3]
    at_m = 0.5 * (p.start_m + p.end_m)
    ongoing = ongoing_phase(plan, at_m)
    assert ongoing.kind == p.kind
    assert ongoing.elapsed_s == pytest.approx(plan.time_at(at_m) - p.start_s) and 0.0 < ongoing.elapsed_s < p.duration_s


def test_a_replan_judges_the_phase_the_driver_is_in_whole():
    # 4 s left of a coasting phase, a minute of power, the final stop: a short phase in two
    u = np.array([0.0, 1.0, 1.0, 1.0, -0.5])
    t_at = np.array([0.0, 4.0, 24.0, 44.0, 64.0, 90.0])
    rule = DriveabilityRule()
    assert not check_rule(u, t_at, rule).meets_rule
    whole = check_rule(u, t_at, rule.continuing("coast", 30.0))      # coasting for 30 s already
    assert whole.meets_rule and whole.shortest_phase_s == pytest.approx(34.0)
    assert whole.changes_per_min == pytest.approx(2 / (120.0 / 60.0))   # over the running time with it
    other = check_rule(u, t_at, rule.continuing("power", 30.0))      # a new phase now: a change more, short
    assert not other.meets_rule and other.n_changes == 3
    phases = [DrivePhase(k, 0.0, 0.0, a, b, 0.0, 0.0, 0, 1) for k, a, b in
              (("coast", 0.0, 4.0), ("power", 4.0, 64.0), ("brake", 64.0, 90.0))]
    assert assess(phases, rule.continuing("coast", 30.0)).meets_rule and not assess(phases, rule).meets_rule
    with pytest.raises(ValueError, match="ongoing_kind"):
        DriveabilityRule(ongoing_kind="cruise")
    for elapsed in (float("nan"), float("inf")):
        with pytest.raises(ValueError, match="ongoing_elapsed_s"):
            rule.continuing("coast", elapsed)


def test_a_late_train_catches_up_by_a_power_phase_and_costs_less_than_timetable_driving(default_plan):
    problem, result = default_plan
    plan = Plan.from_command(problem, result.u, result.trajectory)
    late = _state_on(problem, result, 0.4, 0.0, -3.5)    # 3.5 m/s slow: the plan's rest arrives late
    continuation = _warm_start(late, plan)
    assert not late.trajectory_residuals(late.simulate(continuation)).feasible
    rule = DriveabilityRule().continuing(*ongoing_phase(plan, late.start_m))
    u = catch_up_start(late, continuation, rule)
    assert u is not None and u[0] == 1.0
    traj = late.simulate(u)
    assert late.trajectory_residuals(traj).feasible and assess(phases_of(late, u, traj), rule).meets_rule
    res = replan(late, plan, budget_s=0.45)
    assert res.plan.residuals.feasible
    assert res.plan.energy_j < feasible_start(late).trajectory.net_energy_j
    # a train on time needs no catch-up
    on_time = _state_on(problem, result, 0.4, 0.0, 0.0)
    assert catch_up_start(on_time, _warm_start(on_time, plan), rule) is None


def test_replan_says_when_the_schedule_cannot_be_met(default_plan):
    problem, result = default_plan
    late = JourneyProblem(problem.sim, 100_000.0, problem.destination_m, problem.arrival_time_s,
                          start_speed_mps=40.0, start_time_s=problem.arrival_time_s - 200.0,
                          segment_origin_m=problem.segment_origin_m)
    res = replan(late, Plan.from_command(problem, result.u, result.trajectory), budget_s=1.0)
    assert res.status == "infeasible" and "cannot arrive on time" in res.reason
    assert res.plan is not None and res.plan.residuals.max_overspeed_mps <= 0.5 / 3.6


def test_the_dask_executor_gives_the_local_result(small_journey):
    distributed = pytest.importorskip("distributed")
    from train_advisory.planning.executors import DaskExecutor, KernelThreads
    settings = OptimizerSettings(stages=(SearchStage(5, 0.1, False, 15),), seed=7)
    local = optimize(small_journey, settings, executor=KernelThreads())
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, host="127.0.0.1", dashboard_address=None,
                                  processes=True) as cluster:
        executor = DaskExecutor(cluster.scheduler_address)
        try:
            remote = optimize(small_journey, settings, executor=executor)
        finally:
            executor.close()
    np.testing.assert_array_equal(local.u, remote.u)
    assert local.energy_kwh == remote.energy_kwh and local.evaluations == remote.evaluations


def test_the_process_pool_gives_the_local_result(small_journey):
    from train_advisory.planning.executors import KernelThreads, ProcessPool
    settings = OptimizerSettings(stages=(SearchStage(5, 0.1, False, 5),), seed=3)
    pool = ProcessPool(2)
    try:
        remote = optimize(small_journey, settings, executor=pool)
    finally:
        pool.close()
    local = optimize(small_journey, settings, executor=KernelThreads())
    np.testing.assert_array_equal(local.u, remote.u)


def test_impossible_requests_are_refused(bundled):
    sim = bundled["sim"]
    with pytest.raises(InputError, match="beyond the end of the line"):
        JourneyProblem(sim, 51_900.0, 150_000.0, 1500.0)
    with pytest.raises(InputError, match="cannot arrive at 131000 m by 900.0 s"):
        optimize(JourneyProblem(sim, 51_900.0, 131_000.0, 900.0), SETTINGS)
    with pytest.raises(InputError, match="not ahead"):
        JourneyProblem(sim, 131_000.0, 51_900.0, 1500.0)


def test_a_start_a_little_behind_the_origin_belongs_to_the_first_segment(default_plan):
    """Odometry noise at the platform: a train standing 0.3 m behind the journey's origin (found
    by the bag-replay test, where it crashed the first plan)."""
    problem, result = default_plan
    origin = problem.segment_origin_m
    behind = JourneyProblem(problem.sim, origin - 0.3, problem.destination_m, problem.arrival_time_s,
                            start_time_s=problem.start_time_s, segment_origin_m=origin)
    assert behind.first_segment == 0 and behind.n_segments == problem.n_segments
    assert behind.segment_bounds_m()[0] == origin
    res = replan(behind, Plan.from_command(problem, result.u, result.trajectory), budget_s=2.0)
    assert res.plan is not None and res.plan.residuals.feasible

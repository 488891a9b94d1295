"""The replan's choice between the previous plan's continuation and what the search found."""

import math

from train_advisory.onboard.replan import RESERVE_WORTH_J, previous_is_better

KWH = 3.6e6


def test_a_continuation_that_keeps_the_aim_is_kept_unless_the_search_found_cheaper():
    assert previous_is_better(500 * KWH, 1136.0, 501 * KWH, aim_arrival_s=1137.0)
    assert previous_is_better(500 * KWH, 1137.0, 500 * KWH, aim_arrival_s=1137.0)
    assert not previous_is_better(500 * KWH, 1136.0, 499 * KWH, aim_arrival_s=1137.0)


def test_winning_the_reserve_back_is_worth_a_little_energy_not_a_lot():
    # the continuation arrives 2 s after the aim (inside the schedule's tolerance)
    late = 1139.0
    assert not previous_is_better(500 * KWH, late, 500 * KWH + 0.5 * RESERVE_WORTH_J, aim_arrival_s=1137.0)
    assert previous_is_better(500 * KWH, late, 500 * KWH + 2 * RESERVE_WORTH_J, aim_arrival_s=1137.0)
    # 66 kWh more for the same journey (seen in a demo): the continuation stays
    assert previous_is_better(43.9 * KWH, late, 109.9 * KWH, aim_arrival_s=1137.0)
    # negative energies (regeneration) compare the same way
    assert previous_is_better(-90 * KWH, late, -60 * KWH, aim_arrival_s=1137.0)
    assert not previous_is_better(-90 * KWH, late, -95 * KWH, aim_arrival_s=1137.0)
    # a continuation that does not stop has no arrival: only a much dearer search loses to it
    assert not previous_is_better(500 * KWH, math.inf, 500.5 * KWH, aim_arrival_s=1137.0)


def test_a_continuation_off_the_plan_is_run_with_its_stop_adapted_and_judged_to_the_tolerance(bundled):
    """From a state 20 m short of where the plan has the train, 3.5 s late, the plan's own command
    is still moving when its run ends at the scheduled arrival; run as the
    driver goes on with it (the stop adapted, until the tolerance is up) it is on time, and a replan
    without the time to search keeps it rather than fall back to timetable driving."""
    import numpy as np

    from train_advisory.onboard.replan import PlanStatus, _warm_start, continuation_run, replan
    from train_advisory.planning.feasible_start import feasible_start
    from train_advisory.planning.plan import Plan
    from train_advisory.planning.problem import JourneyProblem

    sim = bundled["sim"]
    first = JourneyProblem(sim, 51_900.0, 60_000.0, 400.0, start_time_s=100.0, segment_origin_m=51_900.0)
    plan = Plan.from_command(first, feasible_start(first).u)
    s = 56_000.0 - 20.0
    late = JourneyProblem(sim, s, 60_000.0, 400.0, start_speed_mps=plan.speed_at(56_000.0),
                          start_time_s=plan.time_at(s) + 3.5, segment_origin_m=51_900.0)
    u = _warm_start(late, plan)
    plain = late.trajectory_residuals(late.simulate(u))
    assert not plain.feasible and plain.final_speed_mps > 0.5
    run = continuation_run(late, u)
    r = late.trajectory_residuals(run.trajectory)
    assert r.feasible and 0.0 < r.arrival_time_error_s < 5.0, r
    assert np.any(run.u != u)          # the last segments' command moved the stop
    result = replan(late, plan, budget_s=0.0)   # no time to search: the continuation, not the fallback
    assert result.warm_start_used and result.plan is not None and result.plan.residuals.feasible
    assert np.array_equal(result.plan.u, run.u)
    assert result.status is PlanStatus.DEGRADED and "over its 0.00 s budget" in result.reason, result.reason


def test_the_plan_on_the_display_advises_by_the_train_s_own_position():
    import numpy as np
    import pytest

    from train_advisory.sim.driver import ShownPlan

    shown = ShownPlan(np.array([0.0, 200.0, 400.0]), np.array([200.0, 400.0, 600.0]), np.array([1.0, 0.0, -2.0]),
                      np.array([0.0, 20.0, 30.0]))
    assert shown.advice_at(5.0, 150.0).u == 1.0 and shown.advice_at(5.0, 250.0).u == 0.0
    assert shown.advice_at(5.0, 500.0).u == -1.0                  # clipped to the command's range
    # the speed's square is linear between the points (the midpoint of 20 and 30 m/s: 25.5, not 25)
    assert shown.advice_at(5.0, 300.0).target_speed_mps == pytest.approx(650.0 ** 0.5)
    assert shown.advice_at(5.0, 900.0).u == -1.0 and shown.advice_at(5.0, 300.0).time_s == 5.0
    # a change shown lead_m before its point: the command of the segment ahead, the speed of here
    assert shown.advice_at(5.0, 190.0, lead_m=15.0).u == 0.0 and shown.advice_at(5.0, 190.0, lead_m=5.0).u == 1.0
    assert shown.advice_at(5.0, 190.0, lead_m=15.0).target_speed_mps == shown.advice_at(5.0, 190.0).target_speed_mps
    # without an end speed the last segment holds its start's speed; with one it slows to it
    assert shown.speed_at(500.0) == pytest.approx(30.0)
    stopping = ShownPlan(shown.start_m, shown.end_m, shown.u, shown.speed_mps, end_speed_mps=0.0)
    assert stopping.speed_at(500.0) == pytest.approx(450.0 ** 0.5) and stopping.speed_at(600.0) == 0.0
    with pytest.raises(ValueError, match="as many segment starts"):
        ShownPlan(np.array([0.0]), np.array([200.0, 400.0]), np.array([1.0]), np.array([0.0]))
    for bad in (float("nan"), -1.0, float("inf")):
        with pytest.raises(ValueError, match="end speed must be a finite number >= 0"):
            ShownPlan(shown.start_m, shown.end_m, shown.u, shown.speed_mps, end_speed_mps=bad)


def test_the_shown_speed_follows_a_braking_curve_where_a_chord_would_hold_the_driver_back():
    """Under a constant deceleration the speed's square falls linearly with distance: the shown
    speed is exact there at any point between the segment starts, where linear interpolation of
    the speed (the chord) lies up to 0.66 m/s under it on 200 m segments from 30 m/s."""
    import numpy as np
    import pytest

    from train_advisory.sim.driver import ShownPlan

    decel, v0, length = 0.9, 30.0, 200.0
    starts = np.arange(0.0, v0 ** 2 / (2 * decel), length)
    speeds = np.sqrt(np.maximum(v0 ** 2 - 2 * decel * starts, 0.0))
    shown = ShownPlan(starts, starts + length, np.full(len(starts), -0.5), speeds, end_speed_mps=0.0)
    x = np.linspace(0.0, starts[-1], 301)
    exact = np.sqrt(v0 ** 2 - 2 * decel * x)
    assert [shown.speed_at(float(p)) for p in x] == pytest.approx(exact.tolist(), abs=1e-9)
    chord = np.interp(x, starts, speeds)
    assert np.max(exact - chord) > 0.6   # what the display showed before

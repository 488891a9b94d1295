"""Driveable plans: the command as a short sequence of power / hold / coast / brake
phases, at most one change of kind a minute and few short phases; what it costs against the free
command; the phases in plan.json and in the advice."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from train_advisory.errors import InputError
from train_advisory.io import resources as bundled
from train_advisory.onboard.advice import advice
from train_advisory.planning.drive_rule import KINDS, DriveabilityRule, kinds_of, phase_of
from train_advisory.planning.optimizer import OptimizerSettings, optimize
from train_advisory.planning.phases import assess, meets_rule, merge_short_phases, phases_of
from train_advisory.planning.plan import Plan
from train_advisory.planning.problem import JourneyProblem

SETTINGS = OptimizerSettings.load(bundled.config_dir() / "optimizer.yaml")
RULE = DriveabilityRule()


@pytest.fixture(scope="module")
def driveable(bundled):
    """The default journey planned with the bundled settings: the phase search from the reference
    DP's run under the rule."""
    problem = JourneyProblem(bundled["sim"], bundled["origin_m"], bundled["destination_m"],
                             bundled["journey"].scheduled_running_time_s)
    return problem, optimize(problem, SETTINGS)


@pytest.fixture(scope="module")
def driveable_free(driveable):
    """The same journey without the reference start: the free phases, then the phase search from
    their command and from the feasible start."""
    problem, _ = driveable
    return problem, optimize(problem, dataclasses.replace(SETTINGS, reference_start=None))


def test_the_bundled_settings_ask_for_driveable_plans():
    assert SETTINGS.driveability == RULE and SETTINGS.phase_iterations >= 50


def test_the_free_path_plan_is_driveable_and_costs_little(driveable_free):
    problem, result = driveable_free
    d = result.driveability
    assert result.residuals.feasible and d.meets_rule
    # driveability costs under 1 % against the best free command found (0 when the phase search
    # beat the free search)
    assert result.free_energy_kwh is not None
    assert 0.0 <= result.driveability_cost_pct <= 1.0, (result.driveability_cost_pct, result.free_energy_kwh)
    assert result.energy_kwh <= 1.01 * result.free_energy_kwh


def test_the_default_journey_plan_is_driveable_feasible_and_made_of_phases(driveable, driveable_free):
    problem, result = driveable
    d = result.driveability
    assert result.stop_reason.startswith("phase search from the reference"), result.stop_reason
    assert result.residuals.feasible
    assert d.meets_rule and d.changes_per_min <= 1.0 and d.short_share <= 0.10
    assert 4 <= len(d.phases) <= 25
    # the reference start gives a cheaper driveable plan than the free path, and one below the free
    # search's own (chattering) command
    _, free = driveable_free
    assert result.energy_kwh < free.energy_kwh and result.energy_kwh < free.free_energy_kwh
    assert result.free_energy_kwh is None    # no free search ran: its cost is the benchmark's to measure
    # the command is made of the phases: one kind per phase, power at 1, coasting at 0, one level each
    for p in d.phases:
        seg = result.u[p.first_segment:p.first_segment + p.n_segments]
        assert all(phase_of(x) == p.kind for x in seg[:-problem.adapt_segments or None]) or p is d.phases[-1]
        if p.kind == "power":
            assert np.all(seg == 1.0)
        if p.kind == "coast":
            assert np.all(seg == 0.0)
    assert d.phases[0].start_m == pytest.approx(problem.start_m) and d.phases[-1].end_m >= problem.destination_m - 1
    assert all(a.end_m == b.start_m for a, b in zip(d.phases, d.phases[1:]))


def test_the_plan_carries_its_phases_and_the_advice_names_the_next_one(driveable):
    problem, result = driveable
    plan = Plan.from_command(problem, result.u, result.trajectory)
    doc = plan.to_dict()
    assert [p["kind"] for p in doc["phases"]] == [p.kind for p in result.driveability.phases]
    assert all(p["kind"] in KINDS for p in doc["phases"])
    second = plan.phases[1]
    here = 0.5 * (plan.phases[0].start_m + second.start_m)
    a = advice(plan, here, plan.speed_at(here), plan.time_at(here))
    assert a.next_change_m == pytest.approx(second.start_m)
    assert a.next_action == {"power": "accelerate", "hold": "hold", "coast": "coast", "brake": "brake"}[second.kind]
    last = advice(plan, plan.phases[-1].start_m + 10.0, 10.0, plan.time_at(plan.phases[-1].start_m + 10.0))
    assert last.next_action == "none" and np.isnan(last.next_change_m)


def test_the_advice_shows_a_change_its_lead_before_the_point_and_then_names_the_one_after(driveable):
    """With ``lead_s`` the advised command is the plan's where the train will be that long from now
    at its speed: a second before the second phase begins, the advice already says it (and names
    the third as next); the planned speed and the time ahead stay those of the train's position."""
    problem, result = driveable
    plan = Plan.from_command(problem, result.u, result.trajectory)
    first, second, third = plan.phases[:3]
    v = plan.speed_at(second.start_m)
    here = second.start_m - 0.5 * v        # half a second before the change at the train's speed
    at_once = advice(plan, here, v, plan.time_at(here))
    led = advice(plan, here, v, plan.time_at(here), lead_s=1.0)
    action = {"power": "accelerate", "hold": "hold", "coast": "coast", "brake": "brake"}
    assert at_once.u == plan.u_at(here) and at_once.next_change_m == pytest.approx(second.start_m)
    assert led.u == plan.u_at(second.start_m + 0.5 * v) != at_once.u
    assert led.next_change_m == pytest.approx(third.start_m) and led.next_action == action[third.kind]
    assert led.target_speed_mps == at_once.target_speed_mps and led.time_ahead_s == at_once.time_ahead_s
    # a standing train is shown its own position's command, whatever the lead
    assert advice(plan, first.start_m, 0.0, 0.0, lead_s=5.0).u == plan.u_at(first.start_m)


def test_merging_turns_a_flickering_command_into_long_phases(bundled):
    problem = JourneyProblem(bundled["sim"], bundled["origin_m"], bundled["origin_m"] + 30_000.0, 520.0)
    n = problem.n_segments
    u = np.where(np.arange(n) % 3 == 0, 0.0, 1.0)               # power, power, coast, ... every few seconds
    u[-10:] = -0.6
    before = assess(phases_of(problem, u), RULE)
    assert not before.meets_rule and before.changes_per_min > 5
    merged = merge_short_phases(problem, u, RULE)
    after = assess(phases_of(problem, merged), RULE)
    assert after.meets_rule and len(after.phases) < len(before.phases) / 5


def test_the_fast_verdict_agrees_with_the_phases(bundled):
    problem = JourneyProblem(bundled["sim"], bundled["origin_m"], bundled["origin_m"] + 30_000.0, 520.0)
    rng = np.random.default_rng(3)
    bounds = problem.segment_bounds_m()
    for trial in range(12):
        blocks = rng.integers(1, 30, size=40)
        levels = rng.choice([1.0, 0.5, 0.0, -0.5], size=40)
        u = np.repeat(levels, blocks)[:problem.n_segments]
        u = np.pad(u, (0, problem.n_segments - len(u)), constant_values=-0.5)
        traj = problem.simulate(u, time_limit_s=3000.0)
        pos, order = np.unique(traj.position_m, return_index=True)
        if traj.final_position_m < bounds[-1] - 1:
            continue
        t_at = np.interp(bounds, pos, traj.t_s[order])
        rule = dataclasses.replace(RULE, max_changes_per_min=float(rng.uniform(0.5, 6.0)))
        assert meets_rule(u, t_at, rule) == assess(phases_of(problem, u, traj), rule).meets_rule, trial
    assert list(kinds_of(np.array([1.0, 0.5, 0.0, -0.5]))) == [0, 1, 2, 3]


@pytest.mark.parametrize("section, field, fragment", [
    ({"min_phase_s": -1}, "driveability.min_phase_s", "must be >= 0"),
    ({"max_short_share": 1.5}, "driveability.max_short_share", "must be <= 1"),
    ({"max_changes_per_min": 0}, "driveability.max_changes_per_min", "must be > 0"),
    ({"max_iterations": 0}, "driveability.max_iterations", "must be >= 1"),
    ({"min_phase": 10}, "driveability", "min_phase"),
    ({"reference_start": "finest"}, "driveability.reference_start",
     "must be one of coarse, medium, fine, auto or null"),
    ({"stall_iterations": 0}, "driveability.stall_iterations", "must be >= 1"),
    ({"stall_iterations": 2.5}, "driveability.stall_iterations", "must be an integer"),
    ({"stall_iterations": "never"}, "driveability.stall_iterations", "must be an integer"),
])
def test_a_bad_driveability_section_is_named(tmp_path, section, field, fragment):
    import yaml
    data = yaml.safe_load((bundled.config_dir() / "optimizer.yaml").read_text())
    data["driveability"] = section
    path = tmp_path / "optimizer.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(InputError) as err:
        OptimizerSettings.load(path)
    assert err.value.field.startswith(field) and fragment in str(err.value), str(err.value)


def test_without_the_section_the_free_command_is_the_plan(tmp_path):
    import yaml
    data = yaml.safe_load((bundled.config_dir() / "optimizer.yaml").read_text())
    data.pop("driveability")
    path = tmp_path / "optimizer.yaml"
    path.write_text(yaml.safe_dump(data))
    assert OptimizerSettings.load(path).driveability is None


def test_a_stalled_phase_search_ends_early_with_the_plan_it_would_have_kept(driveable):
    """The bundled settings end a phase search 40 iterations after its last gain of 0.01 %: on the
    default journey each of its searches (``restarts``) finds its plan within about 50 of its 150
    iterations, so it stops well before them with the same energy; without the stall they run them
    all. A fresh plan for the replanner (``start_when_needed``) skips the timetable start the search
    from the reference does not need, and finds the same plan."""
    problem, stalled = driveable
    assert SETTINGS.phase_stall_iterations == 40
    full = optimize(problem, dataclasses.replace(SETTINGS, phase_stall_iterations=None))
    every = SETTINGS.phase_iterations * SETTINGS.phase_restarts
    assert len(full.history) == every
    assert len(stalled.history) < every
    assert stalled.energy_kwh <= full.energy_kwh * (1.0 + 1e-4)
    fast = optimize(problem, SETTINGS, start_when_needed=True)
    assert fast.start is None and np.isnan(fast.start_energy_kwh) and stalled.start is not None
    assert fast.energy_kwh == pytest.approx(stalled.energy_kwh, rel=1e-9)
    assert fast.evaluations == stalled.evaluations - 1   # the start's one run

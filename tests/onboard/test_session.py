"""The replanner's session without ROS: input rules, when to replan, which plan to keep, outputs."""

import dataclasses
import math
import re

import numpy as np
import pytest
from factories import flat_line, simple_train

from train_advisory.errors import InputError
from train_advisory.model.line import SpeedRestriction
from train_advisory.onboard.advice import DriftThresholds
from train_advisory.onboard.replan import PlanStatus, ReplanResult
from train_advisory.onboard.session import ReplanSession, plan_acceptable, replan_start_time_s
from train_advisory.onboard.session_types import (
    ClockJump,
    DiagnosticLevel,
    InputKind,
    JourneyTarget,
    ReplanOutcomeKind,
    ReplanReason,
    ReplanRequest,
    SessionSettings,
    TrainSample,
)
from train_advisory.planning.feasible_start import feasible_start
from train_advisory.planning.plan import Plan
from train_advisory.planning.problem import JourneyProblem, Tolerances
from train_advisory.sim.simulator import Simulator
from train_advisory.units import kmh_to_mps

# a short journey on the bundled line: Besancon platform (51.9 km) to 60 km, 300 s scheduled (the
# minimum-time run takes 221.5 s)
JOURNEY = JourneyTarget("short", origin_m=51_900.0, destination_m=60_000.0, departure_s=100.0, arrival_s=400.0,
                        line_id="lgv_rhin_rhone_est", train_id="tgv_dasye")
LONGER = dataclasses.replace(JOURNEY, journey_id="longer", destination_m=70_000.0, arrival_s=500.0)
SETTINGS = SessionSettings(initial_budget_s=1.0, replan_budget_s=0.5, replan_period_s=30.0,
                           drift=DriftThresholds(5.0, 3.0), stale_after_s=3.0)


def session_on(sim, journey=JOURNEY, settings=SETTINGS) -> ReplanSession:
    session = ReplanSession(sim, journey, settings)
    session.prepare()
    return session


def problem_from(sim, start_m=JOURNEY.origin_m, speed_mps=0.0, time_s=JOURNEY.departure_s) -> JourneyProblem:
    return JourneyProblem(sim, start_m, JOURNEY.destination_m, JOURNEY.arrival_s, start_speed_mps=speed_mps,
                          start_time_s=time_s, segment_origin_m=JOURNEY.origin_m)


@pytest.fixture(scope="module")
def plans(bundled):
    """A feasible plan of JOURNEY (the optimiser's deterministic start), and a command that
    overspeeds (288 km/h into the 230 km/h section around Besancon, full power)."""
    sim = bundled["sim"]
    problem = problem_from(sim)
    good = Plan.from_command(problem, feasible_start(problem).u)
    assert good.residuals.feasible and good.residuals.max_overspeed_mps == 0.0
    fast = problem_from(sim, start_m=52_000.0, speed_mps=80.0)
    over = Plan.from_command(fast, np.ones(fast.n_segments))
    assert over.residuals.max_overspeed_mps > 10.0
    longer = JourneyProblem(sim, LONGER.origin_m, LONGER.destination_m, LONGER.arrival_s, start_speed_mps=0.0,
                            start_time_s=LONGER.departure_s, segment_origin_m=LONGER.origin_m)
    longer_plan = Plan.from_command(longer, feasible_start(longer).u)
    assert longer_plan.residuals.feasible
    return {"good": good, "over": over, "longer": longer_plan}


def result(status, plan, reason="") -> ReplanResult:
    return ReplanResult(status, plan, reason, wall_s=0.25, evaluations=1, warm_start_used=False)


def first_request(session, now_s=100.0) -> ReplanRequest:
    decision = session.next_replan(now_s)
    assert decision.request is not None, decision
    return decision.request


def on_plan(session, plan, position_m, *, late_s=0.0, slow_mps=0.0):
    """A sample at ``position_m`` where the plan has the train, ``late_s`` later, ``slow_mps`` slower."""
    verdict = session.receive_state(position_m, plan.speed_at(position_m) - slow_mps,
                                    plan.time_at(position_m) + late_s)
    assert verdict.accepted, verdict


def with_plan(bundled, plans, status=PlanStatus.OK) -> ReplanSession:
    session = session_on(bundled["sim"])
    session.receive_state(JOURNEY.origin_m, 0.0, 90.0)
    assert session.install(first_request(session, 90.0), result(status, plans["good"])).installed
    return session


# -- statuses -------------------------------------------------------------------------------------
def test_plan_status_is_the_wire_string():
    assert PlanStatus.DEGRADED == "degraded" and f"plan {PlanStatus.NONE}" == "plan none"
    assert {s.value for s in PlanStatus} == {"ok", "degraded", "stale", "infeasible", "none"}


# -- inputs ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("position_m, speed_mps, time_s, fragment", [
    (math.nan, 10.0, 11.0, "not finite"),
    (55_000.0, math.inf, 11.0, "not finite"),
    (55_000.0, 10.0, math.nan, "time stamp is not finite"),
    (55_000.0, -3.0, 11.0, "speed_mps -3 is negative"),
    (-1.0, 10.0, 11.0, "outside the line"),
    (137_501.0, 10.0, 11.0, "outside the line"),
    (55_100.0, 10.0, 9.0, "goes back from 10.000 s"),
    (54_994.0, 10.0, 11.0, "jumped back from 55000.0 to 54994.0 m"),
])
def test_a_bad_train_state_is_rejected_counted_and_leaves_the_last_sample(bundled, position_m, speed_mps, time_s,
                                                                          fragment):
    session = session_on(bundled["sim"])
    assert session.receive_state(55_000.0, 10.0, 10.0, received_monotonic_s=7.0).accepted
    verdict = session.receive_state(position_m, speed_mps, time_s)
    assert not verdict.accepted and fragment in verdict.reason
    assert session.sample == TrainSample(55_000.0, 10.0, 10.0, 7.0)
    tally = session.rejections(InputKind.STATE)
    assert tally.count == 1 and tally.last_reason == verdict.reason
    diag = session.diagnostics(10.5).values
    assert diag["rejected_inputs"] == "1" and diag["last_rejection"] == verdict.reason


def test_odometry_may_step_back_a_little_and_time_may_stand_still(bundled):
    session = session_on(bundled["sim"])
    assert session.receive_state(55_000.0, 10.0, 10.0).accepted
    assert session.receive_state(54_996.0, 0.0, 10.0).accepted       # 4 m back, same stamp
    assert session.sample.position_m == 54_996.0 and session.rejections(InputKind.STATE).count == 0


def test_non_finite_energy_is_rejected_and_the_meter_kept(bundled):
    session = session_on(bundled["sim"])
    assert session.receive_energy(5e6, 1e6).accepted
    assert not session.receive_energy(math.nan, 0.0).accepted
    assert session.consumed_energy_j == 4e6 and session.rejections(InputKind.ENERGY).count == 1
    session.receive_state(55_000.0, 10.0, 10.0)
    assert session.advice(10.0).consumed_energy_j == 4e6


BAD_JOURNEYS = {   # kind: (changes, fragment of the reason); a msg_json ``null`` is a NaN too
    "origin NaN": ({"origin_m": math.nan}, "origin_m is not finite"),
    "destination NaN": ({"destination_m": math.nan}, "destination_m is not finite"),
    "departure NaN": ({"departure_s": math.nan}, "departure_s is not finite"),
    "arrival Infinity": ({"arrival_s": math.inf}, "arrival_s is not finite"),
    "destination off the line": ({"destination_m": 140_000.0}, "destination_m 140000 is outside the line"),
    "destination at 0": ({"destination_m": 0.0, "origin_m": 0.0}, "destination_m 0 is outside the line"),
    "origin off the line": ({"origin_m": -5.0}, "origin_m -5 is outside the line"),
    "destination behind": ({"destination_m": 50_000.0}, "not ahead of origin_m 51900"),
    "arrival at departure": ({"arrival_s": 100.0}, "arrival_s 100 is not after departure_s 100"),
    "arrival before departure": ({"arrival_s": 50.0}, "arrival_s 50 is not after departure_s 100"),
    "faster than possible": ({"arrival_s": 300.0}, "scheduled running time 200.0 s (departure_s 100 to arrival_s "
                                                   "300) is under the minimum running time 221.5 s"),
    "another line": ({"line_id": "ch_stgallen_wil"}, "line_id 'ch_stgallen_wil' is not the line this stack runs "
                                                     "('lgv_rhin_rhone_est')"),
    "another train": ({"train_id": "flirt"}, "train_id 'flirt' is not the train this stack runs ('tgv_dasye')"),
    "no line": ({"line_id": ""}, "line_id is empty (this stack runs line 'lgv_rhin_rhone_est')"),
    "no train": ({"train_id": ""}, "train_id is empty (this stack runs train 'tgv_dasye')"),
    "restriction off the line": ({"restrictions": (SpeedRestriction(130_000.0, 140_000.0, 20.0),)},
                                 "restriction 0 (130000 to 140000 m) is not a stretch of the line"),
    "restriction backwards": ({"restrictions": (SpeedRestriction(56_000.0, 55_000.0, 20.0),)},
                              "restriction 0 (56000 to 55000 m) is not a stretch of the line"),
    "restriction NaN": ({"restrictions": (SpeedRestriction(55_000.0, 56_000.0, math.nan),)},
                        "restriction 0 is not finite"),
    "restriction at walking pace": ({"restrictions": (SpeedRestriction(55_000.0, 56_000.0, 0.5),)},
                                    "restriction 0: limit 0.5 m/s is outside 1.39 to 138.9 m/s"),
    "too many restrictions": ({"restrictions": tuple(SpeedRestriction(55_000.0 + i, 55_001.0 + i, 20.0)
                                                     for i in range(201))}, "201 temporary speed restrictions"),
}


@pytest.mark.parametrize("kind", list(BAD_JOURNEYS))
def test_a_bad_journey_is_rejected_and_the_current_one_and_its_plan_kept(bundled, plans, kind):
    changes, fragment = BAD_JOURNEYS[kind]
    session = with_plan(bundled, plans)
    plan_id = session.plan_id
    verdict = session.receive_journey(dataclasses.replace(JOURNEY, journey_id="bad", **changes))
    assert not verdict.accepted and fragment in verdict.reason, verdict.reason
    assert session.journey == JOURNEY and session.pending_journey is None
    assert session.plan is plans["good"] and session.plan_id == plan_id and session.status is PlanStatus.OK
    assert session.next_replan(100.0).reason is not ReplanReason.NO_PLAN       # nothing to plan anew
    out = session.plan_output()
    assert out.journey == JOURNEY and out.plan is plans["good"] and out.status is PlanStatus.OK
    assert session.rejections(InputKind.JOURNEY).count == 1
    d = session.diagnostics(91.0)
    assert d.values["rejected_journeys"] == "1" and fragment in d.values["last_journey_rejection"]
    # the display's notice: which journey was rejected, why, and which one is kept
    assert d.values["journey_notice"].startswith("journey 'bad' rejected: ") and fragment in d.values["journey_notice"]
    assert d.values["journey_notice"].endswith("journey 'short' kept") and d.level is DiagnosticLevel.WARN
    assert d.message.startswith("plan ok; journey 'bad' rejected")
    if changes.get("line_id") != "" and changes.get("train_id") != "":   # the stack's own journey may omit them
        with pytest.raises(InputError, match=re.escape(fragment)):
            ReplanSession(bundled["sim"], dataclasses.replace(JOURNEY, **changes), source="j.yaml")


def test_a_journey_ending_where_the_train_already_is_is_rejected(bundled, plans):
    session = with_plan(bundled, plans)
    on_plan(session, plans["good"], 58_000.0)
    verdict = session.receive_journey(dataclasses.replace(JOURNEY, journey_id="behind", destination_m=57_000.0,
                                                          arrival_s=1_000.0))
    assert not verdict.accepted and "the train at 58000 m is already at or past destination_m 57000" in verdict.reason
    assert session.plan is plans["good"] and session.status is PlanStatus.OK and session.journey == JOURNEY


def test_a_new_journey_is_pending_and_replaces_the_plan_only_with_its_own_valid_first_plan(bundled, plans):
    session = with_plan(bundled, plans)
    old_id = session.plan_id
    on_plan(session, plans["good"], 53_000.0)
    assert session.next_replan(110.0).reason is ReplanReason.NOT_DUE
    assert session.receive_journey(LONGER).accepted
    # the current journey and its plan stay, marked degraded, until the new journey has a plan
    assert session.journey == JOURNEY and session.pending_journey == LONGER
    assert session.plan is plans["good"] and session.plan_id == old_id
    assert session.status is PlanStatus.DEGRADED and "new journey longer pending" in session.reason
    out = session.plan_output()
    assert out.journey == JOURNEY and out.plan is plans["good"]
    assert session.advice(110.0).plan_id == old_id and session.advice(110.0).action != "none"
    assert session.diagnostics(110.0).values["pending_journey"] == "longer"
    decision = session.next_replan(110.0)
    assert decision.reason is ReplanReason.NO_PLAN and decision.request.journey == LONGER
    assert decision.request.previous is None                   # a first plan, on the new journey's grid
    assert session.next_replan(110.5, busy=True).reason is ReplanReason.BUSY
    outcome = session.install(decision.request, result(PlanStatus.OK, plans["longer"]))
    assert outcome.installed and outcome.status is PlanStatus.OK
    assert session.journey == LONGER and session.pending_journey is None and session.plan is plans["longer"]
    assert session.status is PlanStatus.OK and session.plan_id not in ("", old_id)
    out = session.plan_output()
    assert out.journey == LONGER and out.plan is plans["longer"]
    assert session.rejections(InputKind.JOURNEY).count == 0 and session.diagnostics(111.0).values["journey_id"] == \
        "longer"


def test_a_replan_for_the_old_journey_is_never_installed_under_the_new_one(bundled, plans):
    session = with_plan(bundled, plans)
    on_plan(session, plans["good"], 53_000.0)
    old_request = session.next_replan(1_000.0).request          # a periodic replan of JOURNEY, in flight...
    assert old_request.journey == JOURNEY
    assert session.receive_journey(LONGER).accepted               # ...when a new journey comes
    new_request = session.next_replan(1_000.0).request
    assert session.install(new_request, result(PlanStatus.OK, plans["longer"])).installed
    late = session.install(old_request, result(PlanStatus.OK, plans["good"]))
    assert late.kind is ReplanOutcomeKind.DROPPED and "journey changed" in late.reason
    out = session.plan_output()
    assert out.journey == LONGER and out.plan is plans["longer"] and session.status is PlanStatus.OK
    # a failure of the old journey's replan does not touch the new journey's plan either
    assert session.fail(old_request, "replan failed: boom").kind is ReplanOutcomeKind.DROPPED
    assert session.status is PlanStatus.OK and session.plan is plans["longer"]


def test_a_replan_of_the_current_journey_while_another_is_pending_is_kept_under_the_current_one(bundled, plans):
    session = with_plan(bundled, plans)
    on_plan(session, plans["good"], 53_000.0)
    old_request = session.next_replan(1_000.0).request
    assert session.receive_journey(LONGER).accepted
    other = dataclasses.replace(plans["good"], energy_j=plans["good"].energy_j + 1.0)
    assert session.install(old_request, result(PlanStatus.OK, other)).installed
    assert session.journey == JOURNEY and session.plan is other and session.status is PlanStatus.DEGRADED
    # the new journey's first plan fails: the current journey's status comes back (that of ``other``)
    assert session.install(session.next_replan(1_001.0).request, result(PlanStatus.DEGRADED, None, "x")).kind \
        is ReplanOutcomeKind.JOURNEY_REJECTED
    assert session.journey == JOURNEY and session.plan is other and session.status is PlanStatus.OK


def _failed(plans):
    over_limit = result(PlanStatus.OK, plans["over"])
    no_plan = result(PlanStatus.DEGRADED, None, "the replanned command exceeds the speed limit; not returned")
    missed = plans["longer"]
    missed = dataclasses.replace(missed, residuals=dataclasses.replace(missed.residuals, feasible=False))
    off_tolerance = result(PlanStatus.DEGRADED, missed, "the plan misses a punctuality tolerance")
    nan_energy = result(PlanStatus.OK, dataclasses.replace(plans["longer"], energy_j=math.nan))
    return {"over the limit": over_limit, "no plan": no_plan, "off tolerance": off_tolerance,
            "NaN energy": nan_energy}


@pytest.mark.parametrize("kind", ["over the limit", "no plan", "off tolerance", "NaN energy", "raises"])
def test_a_new_journey_whose_first_plan_fails_is_rejected_and_the_old_journey_and_plan_kept(bundled, plans, kind):
    session = with_plan(bundled, plans)
    old_id = session.plan_id
    on_plan(session, plans["good"], 53_000.0)
    assert session.receive_journey(LONGER).accepted and session.status is PlanStatus.DEGRADED
    request = session.next_replan(110.0).request
    if kind == "raises":    # the replan raised (as one on a NaN journey can)
        outcome = session.fail(request, "replan failed: cannot convert float NaN to integer")
    else:
        outcome = session.install(request, _failed(plans)[kind])
    assert outcome.kind is ReplanOutcomeKind.JOURNEY_REJECTED and not outcome.installed
    assert session.journey == JOURNEY and session.pending_journey is None
    assert session.plan is plans["good"] and session.plan_id == old_id
    assert session.status is PlanStatus.OK and session.reason == ""            # the status it had before
    tally = session.rejections(InputKind.JOURNEY)
    assert tally.count == 1 and tally.last_reason.startswith("journey 'longer': its first plan")
    d = session.diagnostics(110.0)
    assert d.level is DiagnosticLevel.WARN and "journey 'longer' rejected" in d.values["journey_notice"]
    assert d.values["rejected_journeys"] == "1" and d.values["pending_journey"] == ""
    out = session.plan_output()
    assert out.journey == JOURNEY and out.plan is plans["good"]
    # replanning goes on for the kept journey, and the notice goes once a journey is taken
    assert session.next_replan(200.0).request.journey == JOURNEY
    assert session.receive_journey(LONGER).accepted and session.journey_notice == ""


def test_a_pending_journey_the_train_has_run_past_is_rejected(bundled, plans):
    session = with_plan(bundled, plans)
    on_plan(session, plans["good"], 53_000.0)
    short = dataclasses.replace(JOURNEY, journey_id="shorter", destination_m=56_000.0, arrival_s=400.0)
    assert session.receive_journey(short).accepted
    on_plan(session, plans["good"], 56_000.0)
    decision = session.next_replan(300.0)
    assert decision.request is None or decision.request.journey == JOURNEY
    assert session.pending_journey is None and session.journey == JOURNEY and session.plan is plans["good"]
    assert "already at or past destination_m 56000" in session.rejections(InputKind.JOURNEY).last_reason


def test_the_same_journey_again_changes_nothing_and_the_current_one_cancels_a_pending_one(bundled, plans):
    session = with_plan(bundled, plans)
    plan_id = session.plan_id
    assert session.receive_journey(JOURNEY).accepted           # a latched journey delivered again
    assert session.pending_journey is None and session.plan_id == plan_id and session.status is PlanStatus.OK
    assert session.receive_journey(LONGER).accepted
    assert session.receive_journey(LONGER).accepted and session.pending_journey == LONGER
    assert session.receive_journey(JOURNEY).accepted
    assert session.pending_journey is None and session.status is PlanStatus.OK and session.plan_id == plan_id


def test_the_minimum_running_time_is_computed_once_per_origin_and_destination(bundled, plans, monkeypatch):
    from train_advisory.onboard import session as session_module
    calls = []
    real = session_module.minimum_time_run
    monkeypatch.setattr(session_module, "minimum_time_run", lambda *a, **k: calls.append(a[1:]) or real(*a, **k))
    session = with_plan(bundled, plans)
    assert calls == [(JOURNEY.origin_m, JOURNEY.destination_m)]     # the session's own journey
    assert session.minimum_running_time_s(JOURNEY.origin_m, JOURNEY.destination_m) == pytest.approx(221.5, abs=0.1)
    later = dataclasses.replace(JOURNEY, journey_id="later", departure_s=200.0, arrival_s=500.0)
    assert session.receive_journey(later).accepted
    assert len(calls) == 1                                          # same origin and destination: cached
    assert session.receive_journey(LONGER).accepted and len(calls) == 2


def test_a_wind_forecast_rebuilds_the_simulator_and_makes_a_replan_due():
    sim = Simulator(flat_line(10_000.0), simple_train())
    journey = JourneyTarget("flat", 0.0, 8_000.0, 0.0, 400.0)
    session = ReplanSession(sim, journey, SETTINGS)
    bad = session.receive_wind([0.0, 0.0], [1.0, 2.0], "/wind/forecast")
    assert not bad.accepted and "strictly increasing" in bad.reason and "/wind/forecast" in bad.reason
    assert session.sim is sim and session.rejections(InputKind.WIND).count == 1
    assert session.receive_wind([0.0, 10_000.0], [-5.0, -5.0]).accepted
    assert session.sim is not sim and session.sim.wind(5_000.0) == -5.0
    assert session.sim.line is sim.line and session.sim.dt_s == sim.dt_s


# -- when to replan -------------------------------------------------------------------------------
def test_no_replan_is_decided_while_the_engine_is_prepared_and_the_diagnostics_say_so():
    """A session starts preparing: with a train sample and no plan, nothing is decided until
    prepare() has driven every compiled variant; the diagnostics warn "preparing" and report,
    once ready, how long it took and how many functions were compiled (none: already loaded)."""
    sim = Simulator(flat_line(10_000.0), simple_train())
    session = ReplanSession(sim, JourneyTarget("flat", 0.0, 8_000.0, 0.0, 400.0), SETTINGS)
    assert session.receive_state(0.0, 0.0, 0.0).accepted
    assert not session.ready and session.next_replan(0.0).reason is ReplanReason.PREPARING
    assert not session.next_replan(0.0).due
    d = session.diagnostics(0.0)
    assert d.level is DiagnosticLevel.WARN and d.message.startswith("preparing") and d.values["ready"] == "false"
    assert session.advice(0.0).status is PlanStatus.NONE and "preparing" in session.reason
    report = session.prepare()
    assert session.ready and session.prepare() is report          # idempotent: prepared once
    assert {v.name for v in report.variants} >= {"speed_target_run", "batch_runs", "advance", "reference_dp_rule"}
    d = session.diagnostics(0.0)
    assert d.values["ready"] == "true" and not d.message.startswith("preparing")
    assert float(d.values["warm_up_s"]) > 0.0 and int(d.values["compiled_at_start"]) == report.compiled
    assert session.reason == "no plan yet"
    decision = session.next_replan(0.0)
    assert decision.reason is ReplanReason.NO_PLAN and decision.due


def test_no_sample_no_replan_and_a_first_plan_is_due_at_once(bundled):
    session = session_on(bundled["sim"])
    assert session.next_replan(0.0).reason is ReplanReason.NO_STATE and not session.next_replan(0.0).due
    session.receive_state(JOURNEY.origin_m, 0.0, 50.0)
    assert session.next_replan(50.0, busy=True).reason is ReplanReason.BUSY
    decision = session.next_replan(50.0)
    assert decision.reason is ReplanReason.NO_PLAN and decision.due
    assert decision.request.sample.time_s == 50.0 and decision.request.previous is None
    assert decision.request.sim is bundled["sim"] and decision.request.journey == JOURNEY


def test_a_replan_is_due_each_period_and_when_drifting_not_while_busy(bundled, plans):
    plan = plans["good"]
    session = with_plan(bundled, plans)
    on_plan(session, plan, 53_000.0)
    assert session.next_replan(100.0).reason is ReplanReason.NOT_DUE          # replanned at 90 s
    assert session.next_replan(119.9).reason is ReplanReason.NOT_DUE
    assert session.next_replan(120.0, busy=True).reason is ReplanReason.BUSY
    decision = session.next_replan(120.0)
    assert decision.reason is ReplanReason.PERIOD and decision.request.previous is plan
    assert session.next_replan(121.0).reason is ReplanReason.NOT_DUE           # the period restarts at 120 s
    on_plan(session, plan, 54_000.0, late_s=4.9)
    assert session.next_replan(121.0).reason is ReplanReason.NOT_DUE
    on_plan(session, plan, 54_100.0, late_s=5.5)
    assert session.next_replan(121.0).reason is ReplanReason.DRIFT
    on_plan(session, plan, 56_000.0)                                           # back on the plan
    assert session.next_replan(122.0).reason is ReplanReason.NOT_DUE
    on_plan(session, plan, 56_100.0, slow_mps=2.9)
    assert session.next_replan(122.0).reason is ReplanReason.NOT_DUE
    on_plan(session, plan, 56_200.0, slow_mps=3.5)
    assert session.next_replan(123.0, busy=True).reason is ReplanReason.BUSY
    assert session.next_replan(123.0).reason is ReplanReason.DRIFT


def test_a_train_waiting_at_the_origin_for_its_departure_is_not_behind_its_plan(bundled, plans):
    session = with_plan(bundled, plans)            # planned at 90 s from the departure at 100 s
    session.receive_state(JOURNEY.origin_m, 0.0, 91.0)    # 9 s before the plan's time there: waiting
    assert session.next_replan(91.0).reason is ReplanReason.WAITING
    assert session.next_replan(120.0).reason is ReplanReason.PERIOD   # the period still holds
    session.receive_state(JOURNEY.origin_m + 3.0, 0.0, 120.5)  # standing, but off the platform: drifted
    assert session.next_replan(120.5).reason is ReplanReason.DRIFT


def test_a_plan_aims_at_the_reserve_and_is_on_time_within_the_schedule_s_tolerance(bundled, plans):
    good = plans["good"]            # planned without a reserve: arrives at the schedule (400 s)
    session = with_plan(bundled, plans)
    problem = session.problem_for(first_request(session, 120.0))
    assert (problem.arrival_time_s, problem.time_reserve_s, problem.aim_arrival_s) == (400.0, 3.0, 397.0)
    # on time against the schedule: a replan that cannot win the reserve back keeps such a plan
    assert problem.trajectory_residuals(problem.simulate(good.u)).feasible
    # but the search's constraints aim 3 s earlier: the run ends at 397 s, short of the stop
    g = problem.constraint_values(problem.simulate_batch(good.u[None, :]))[0]
    assert g[1] > 0.0
    aimed = feasible_start(problem)
    assert problem.aim_arrival_s - 2.0 <= aimed.trajectory.arrival_time_s <= problem.aim_arrival_s
    assert aimed.residuals.feasible
    with pytest.raises(InputError, match="time_reserve_s"):   # a reserve is less than the tolerance
        dataclasses.replace(problem, time_reserve_s=5.0)


def test_nothing_is_replanned_within_50_m_of_the_destination(bundled, plans):
    session = session_on(bundled["sim"])               # not even a first plan
    session.receive_state(JOURNEY.destination_m - 49.0, 5.0, 380.0)
    assert session.next_replan(380.0).reason is ReplanReason.ARRIVING
    session = with_plan(bundled, plans)
    session.receive_state(JOURNEY.destination_m - 51.0, 30.0, 1_000.0)     # far off the plan and late
    assert session.next_replan(1_000.0).reason is ReplanReason.PERIOD
    session.receive_state(JOURNEY.destination_m - 50.0, 30.0, 1_001.0)
    assert session.next_replan(2_000.0).reason is ReplanReason.ARRIVING


# -- the departure rule and the problem -----------------------------------------------------------
@pytest.mark.parametrize("position_m, speed_mps, time_s, start_s", [
    (51_900.0, 0.0, 40.0, 100.0),     # standing at the platform before the departure: from the departure
    (51_900.5, 0.0, 40.0, 100.0),     # odometry noise at the platform
    (51_900.0, 0.0, 130.0, 130.0),    # departure passed: from now
    (51_900.0, 0.1, 40.0, 40.0),      # already moving
    (51_902.0, 0.0, 40.0, 40.0),      # standing, but not at the origin
])
def test_the_departure_rule(bundled, position_m, speed_mps, time_s, start_s):
    sample = TrainSample(position_m, speed_mps, time_s, 0.0)
    assert replan_start_time_s(sample, JOURNEY) == start_s
    session = session_on(bundled["sim"])
    session.receive_state(position_m, speed_mps, time_s)
    problem = session.problem_for(first_request(session, time_s))
    assert problem.start_time_s == start_s and problem.start_m == position_m
    # the plan aims at the arrival less the time reserve (3 s: 5 % of 260 s and more are left)
    assert problem.destination_m == JOURNEY.destination_m and problem.arrival_time_s == JOURNEY.arrival_s
    assert problem.time_reserve_s == 3.0
    assert problem.segment_origin_m == JOURNEY.origin_m and problem.segment_length_m == SETTINGS.segment_length_m


@pytest.mark.parametrize("start_s, reserve_s", [(100.0, 3.0), (340.0, 3.0), (360.0, 2.0), (399.0, 0.05),
                                                (400.0, 0.0), (450.0, 0.0)])
def test_the_time_reserve_is_the_setting_or_a_twentieth_of_the_time_left(bundled, start_s, reserve_s):
    session = session_on(bundled["sim"])
    assert session.time_reserve_s(JOURNEY, start_s) == pytest.approx(reserve_s)
    off = session_on(bundled["sim"], settings=dataclasses.replace(SETTINGS, time_reserve_s=0.0))
    assert off.time_reserve_s(JOURNEY, start_s) == 0.0


# -- installing a replan's result -----------------------------------------------------------------
def test_a_real_first_replan_is_installed_from_the_departure(bundled):
    session = session_on(bundled["sim"])
    session.receive_state(JOURNEY.origin_m, 0.0, 60.0)
    outcome = session.run_replan(first_request(session, 60.0))
    assert outcome.kind is ReplanOutcomeKind.INSTALLED and outcome.status in (PlanStatus.OK, PlanStatus.DEGRADED)
    plan = session.plan
    assert plan.start_time_s == JOURNEY.departure_s and plan.origin_m == JOURNEY.origin_m
    assert plan.residuals.max_overspeed_mps <= Tolerances().overspeed_mps
    assert re.fullmatch(r"[0-9a-f]{12}", outcome.plan_id) and session.plan_id == outcome.plan_id
    assert session.replan_count(outcome.status) == 1
    assert float(session.plan_output().replan_wall_s) > 0.0


def test_a_replan_that_raises_degrades_and_never_propagates(bundled, plans):
    session = with_plan(bundled, plans)
    kept_id = session.plan_id
    beyond = TrainSample(JOURNEY.destination_m + 100.0, 10.0, 200.0, 0.0)   # no problem from past the stop
    request = ReplanRequest(ReplanReason.PERIOD, beyond, plans["good"], JOURNEY, bundled["sim"])
    outcome = session.run_replan(request)
    assert outcome.kind is ReplanOutcomeKind.DEGRADED and outcome.reason.startswith("replan failed: ")
    assert "not ahead of" in outcome.reason
    assert session.plan is plans["good"] and session.plan_id == kept_id
    assert session.status is PlanStatus.DEGRADED and session.reason == outcome.reason


@pytest.mark.parametrize("status", [PlanStatus.OK, PlanStatus.DEGRADED, PlanStatus.INFEASIBLE])
def test_a_plan_over_the_overspeed_tolerance_is_never_installed(bundled, plans, status):
    session = session_on(bundled["sim"])
    session.receive_state(JOURNEY.origin_m, 0.0, 60.0)
    outcome = session.install(first_request(session, 60.0), result(status, plans["over"]))
    assert outcome.kind is ReplanOutcomeKind.DEGRADED and outcome.reason == "replan gave no valid plan"
    assert session.plan is None and session.status is PlanStatus.NONE and session.plan_id == ""
    assert session.replan_count(status) == 1                   # counted, not installed
    kept = with_plan(bundled, plans)
    kept_id = kept.plan_id
    on_plan(kept, plans["good"], 53_000.0)
    out = kept.install(kept.next_replan(1_000.0).request, result(status, plans["over"], "too fast"))
    assert not out.installed and kept.plan is plans["good"] and kept.plan_id == kept_id
    assert kept.status is PlanStatus.DEGRADED and kept.reason == "too fast"


def test_the_acceptance_rule_uses_the_problem_tolerance(bundled, plans):
    over = result(PlanStatus.OK, plans["over"])
    assert not plan_acceptable(over, have_plan=False)
    lax = Tolerances(overspeed_mps=plans["over"].residuals.max_overspeed_mps + 0.01)
    assert plan_acceptable(over, have_plan=False, tolerances=lax)
    assert not plan_acceptable(result(PlanStatus.OK, dataclasses.replace(plans["good"], energy_j=math.nan)), False)
    assert not plan_acceptable(result(PlanStatus.OK, None), False)
    # the session takes its tolerance from its settings (those of the problems it builds)
    session = session_on(bundled["sim"], settings=dataclasses.replace(SETTINGS, tolerances=lax))
    session.receive_state(JOURNEY.origin_m, 0.0, 60.0)
    request = first_request(session, 60.0)
    assert session.problem_for(request).tolerances == lax
    assert session.install(request, over).installed


def test_infeasible_and_degraded_results_without_a_plan_are_installed(bundled, plans):
    for status in (PlanStatus.INFEASIBLE, PlanStatus.DEGRADED):
        session = session_on(bundled["sim"])
        session.receive_state(JOURNEY.origin_m, 0.0, 60.0)
        outcome = session.install(first_request(session, 60.0), result(status, plans["good"], "why"))
        assert outcome.installed and session.plan is plans["good"]
        assert session.status is status and session.reason == "why"


def test_a_degraded_result_keeps_the_old_plan_an_infeasible_one_replaces_it(bundled, plans):
    session = with_plan(bundled, plans)
    first_id = session.plan_id
    other = dataclasses.replace(plans["good"], energy_j=plans["good"].energy_j + 1.0)
    on_plan(session, plans["good"], 53_000.0)
    degraded = session.install(session.next_replan(1_000.0).request,
                               result(PlanStatus.DEGRADED, other, "replan took 2.00 s, over its 1.00 s budget"))
    assert degraded.kind is ReplanOutcomeKind.DEGRADED and session.plan is plans["good"]
    assert session.plan_id == first_id and session.status is PlanStatus.DEGRADED and "budget" in session.reason
    infeasible = session.install(session.next_replan(2_000.0).request,
                                 result(PlanStatus.INFEASIBLE, other, "cannot arrive on time"))
    assert infeasible.installed and session.plan is other and session.plan_id != first_id
    assert session.status is PlanStatus.INFEASIBLE
    ok = session.install(session.next_replan(3_000.0).request, result(PlanStatus.OK, plans["good"]))
    assert ok.installed and session.status is PlanStatus.OK and session.reason == ""


def test_degrading_without_a_plan_changes_nothing(bundled):
    session = session_on(bundled["sim"])
    outcome = session.degrade("replan failed: boom")
    assert outcome.kind is ReplanOutcomeKind.DEGRADED and outcome.reason == "replan failed: boom"
    assert session.status is PlanStatus.NONE and session.reason == "no plan yet"


def test_a_result_for_a_replaced_journey_is_dropped(bundled, plans):
    session = session_on(bundled["sim"])
    session.receive_state(JOURNEY.origin_m, 0.0, 60.0)
    request = first_request(session, 60.0)
    nxt = dataclasses.replace(JOURNEY, journey_id="next", departure_s=200.0, arrival_s=500.0)
    assert session.receive_journey(nxt).accepted
    assert session.status is PlanStatus.NONE and session.reason == "new journey next pending"
    # not replaced yet: the current journey's first plan is still its own
    assert session.install(request, result(PlanStatus.OK, plans["good"])).installed and session.journey == JOURNEY
    request = session.next_replan(60.0).request
    assert request.journey == nxt
    assert session.install(request, result(PlanStatus.OK, plans["longer"])).installed and session.journey == nxt
    stale = ReplanRequest(ReplanReason.PERIOD, session.sample, plans["good"], JOURNEY, bundled["sim"], 0)
    outcome = session.install(stale, result(PlanStatus.OK, plans["good"]))
    assert outcome.kind is ReplanOutcomeKind.DROPPED and session.plan is plans["longer"]


# -- outputs --------------------------------------------------------------------------------------
def test_advice_without_a_sample_is_none_or_stale_with_a_plan(bundled, plans):
    session = session_on(bundled["sim"])
    session.receive_energy(2e6, 0.0)
    a = session.advice(0.0)
    assert a.status is PlanStatus.NONE and a.action == "none" and a.u == 0.0 and a.predicted_energy_j is None
    assert a.consumed_energy_j == 2e6 and a.plan_id == ""
    # a plan, but no train sample (yet)
    request = ReplanRequest(ReplanReason.NO_PLAN, TrainSample(JOURNEY.origin_m, 0.0, 0.0, 0.0), None, JOURNEY,
                            bundled["sim"])
    assert session.install(request, result(PlanStatus.OK, plans["good"])).installed and session.sample is None
    a = session.advice(0.0)
    assert a.status is PlanStatus.STALE and a.action == "none" and a.plan_id == session.plan_id
    assert a.predicted_energy_j is None


def test_advice_follows_the_plan_and_turns_stale(bundled, plans):
    plan = plans["good"]
    session = with_plan(bundled, plans, PlanStatus.INFEASIBLE)
    on_plan(session, plan, 55_000.0, late_s=2.0)
    t = plan.time_at(55_000.0) + 2.0
    a = session.advice(t + 3.0)
    assert a.status is PlanStatus.INFEASIBLE and a.plan_id == session.plan_id
    assert a.position_m == 55_000.0 and a.u == plan.u_at(55_000.0)
    assert a.target_speed_mps == pytest.approx(plan.speed_at(55_000.0)) and a.time_ahead_s == pytest.approx(-2.0)
    assert a.action in ("accelerate", "hold", "coast", "brake")
    assert session.advice(t + 3.01).status is PlanStatus.STALE


def test_the_predicted_arrival_is_the_plan_s_less_the_time_the_train_is_ahead(bundled, plans):
    plan = plans["good"]
    session = with_plan(bundled, plans)
    # waiting at the origin, 10 s before the departure: as late as the plan
    assert session.advice(90.0).predicted_arrival_error_s == pytest.approx(plan.residuals.arrival_time_error_s)
    for late_s in (-3.0, 0.0, 2.0):
        on_plan(session, plan, 55_000.0, late_s=late_s)
        a = session.advice(plan.time_at(55_000.0) + late_s)
        assert a.predicted_arrival_error_s == pytest.approx(plan.residuals.arrival_time_error_s + late_s)
    assert math.isnan(a.on_time_probability)    # no calibration configured: nothing judged


def test_with_a_calibration_each_plan_is_judged_for_punctuality_and_the_advice_says_how_likely(bundled):
    from train_advisory.io import resources
    from train_advisory.onboard.session_types import OnTimeCheck
    from train_advisory.planning.on_time import plan_on_time_probability
    from train_advisory.planning.uncertainty import ParameterUncertainty

    check = OnTimeCheck(ParameterUncertainty.load(resources.calibration_report_path()), draws=100, period_s=60.0)
    session = session_on(bundled["sim"], settings=dataclasses.replace(SETTINGS, on_time=check))
    assert session.on_time is None and session.diagnostics(60.0).values["on_time_probability"] == ""
    session.receive_state(JOURNEY.origin_m, 0.0, 60.0)
    request = first_request(session, 60.0)
    outcome = session.run_replan(request)
    assert outcome.installed
    est = session.on_time
    assert est is not None and est.plan_id == outcome.plan_id and est.draws == 100
    # the same draws judged again, outside the session: the same probability
    again = plan_on_time_probability(session.problem_for(request), session.plan, check.uncertainty, draws=100)
    assert est.probability == again.on_time_probability and 0.0 <= est.probability <= 1.0
    assert session.advice(60.0).on_time_probability == est.probability
    values = session.diagnostics(60.0).values
    assert values["on_time_probability"] == f"{est.probability:.3f}" and values["on_time_plan_id"] == est.plan_id
    # a replan within the period keeps the estimate (of the plan before); after it, a new one
    later = dataclasses.replace(request, previous=session.plan)
    assert session.run_replan(later).installed and session.on_time == est


def test_the_predicted_energy_is_what_the_plan_has_left(bundled, plans):
    plan = plans["good"]
    session = with_plan(bundled, plans)
    session.receive_state(plan.origin_m, 0.0, 100.0)
    assert session.advice(100.0).predicted_energy_j == pytest.approx(plan.energy_j)
    rest = []
    for s in (54_000.0, 57_000.0, JOURNEY.destination_m):
        session.receive_state(s, 10.0, 300.0)
        rest.append(session.advice(300.0).predicted_energy_j)
    traj = plan.trajectory
    used = np.interp(54_000.0, traj.position_m, traj.consumed_j - traj.regenerated_j)
    assert rest[0] == pytest.approx(plan.energy_j - used) and 0.0 < rest[0] < plan.energy_j
    assert abs(rest[2]) < 1e-3 * plan.energy_j      # a feasible plan stops within 10 m of the destination


def test_lowest_limit_over_spans_counts_the_train_length():
    line = flat_line(5_000.0, limits=[(0.0, 100.0), (1_000.0, 60.0), (2_000.0, 100.0)])
    profile = Simulator(line, simple_train(length_m=200.0)).profile
    slow, fast = kmh_to_mps(60.0), kmh_to_mps(100.0)
    starts = np.array([0.0, 800.0, 999.0, 1_500.0, 2_150.0, 2_199.0, 2_200.0, 3_000.0])
    ends = np.array([800.0, 1_000.0, 1_001.0, 1_700.0, 2_300.0, 2_400.0, 2_400.0, 3_000.0])
    expected = [fast, fast, slow, slow, slow, slow, fast, fast]
    assert profile.lowest_limit_mps(starts, ends) == pytest.approx(expected)
    assert float(profile.lowest_limit_mps(1_100.0, 1_200.0)) == pytest.approx(slow)      # scalar span


def test_the_plan_carries_the_lowest_line_limit_of_each_segment(bundled, plans):
    session = with_plan(bundled, plans)
    out = session.plan_output()
    plan, line, train = out.plan, bundled["line"], bundled["train"]
    assert out.status is PlanStatus.OK and out.journey == JOURNEY and len(out.segment_limit_mps) == len(plan.u)
    for a, b, limit in zip(plan.start_m, plan.end_m, out.segment_limit_mps):
        probe = np.arange(a - train.length_m, b, 0.5)    # the track under the train, head on the segment
        expected = min(float(np.min(line.speed_limits.values[np.searchsorted(line.speed_limits.starts_m, probe,
                                                                             side="right") - 1])),
                       train.max_speed_mps)
        assert limit == pytest.approx(expected)
    # the 230 km/h section ends at 54 km: segments reaching it are held to 230, the others to the train's 320
    assert set(np.round(out.segment_limit_mps * 3.6)) == {230.0, 320.0}
    assert session_on(bundled["sim"]).plan_output().segment_limit_mps is None


def test_diagnostics_levels(bundled, plans):
    session = session_on(bundled["sim"])
    d = session.diagnostics(0.0)
    assert d.level is DiagnosticLevel.WARN and d.message == "train state stale (inf s old); plan none"
    assert d.values["state_age_s"] == "inf" and d.values["plan_status"] == "none"
    session = with_plan(bundled, plans)
    session.receive_state(53_000.0, 40.0, 200.0)
    d = session.diagnostics(201.0)
    assert d.level is DiagnosticLevel.OK and d.message == "plan ok"
    assert d.values["replans_ok"] == "1" and d.values["replan_wall_s"] == "0.250" and d.values["state_age_s"] == "1.00"
    d = session.diagnostics(203.5)
    assert d.level is DiagnosticLevel.WARN and d.message == "train state stale (3.5 s old); plan ok"
    session.degrade("replan failed: boom")
    d = session.diagnostics(201.0)
    assert d.level is DiagnosticLevel.WARN and d.message == "plan degraded"
    assert d.values["plan_reason"] == "replan failed: boom"
    assert list(d.values)[:9] == ["plan_status", "plan_reason", "replan_wall_s", "state_age_s", "replans_ok",
                                  "replans_degraded", "replans_infeasible", "rejected_inputs", "last_rejection"]


# -- temporary speed restrictions ----------------------------------------------------------------
TSR = SpeedRestriction(55_000.0, 57_000.0, kmh_to_mps(160.0))


def test_a_restriction_on_the_current_journey_is_taken_at_once_and_replanned_on_its_line(bundled, plans):
    session = with_plan(bundled, plans)
    on_plan(session, plans["good"], 53_000.0)
    in_flight = session.next_replan(200.0).request                       # a replan for the old limits
    assert in_flight is not None
    restricted = dataclasses.replace(JOURNEY, restrictions=(TSR,))
    verdict = session.receive_journey(restricted)
    assert verdict.accepted and "temporary speed restrictions changed" in verdict.reason
    assert session.journey == restricted and session.pending_journey is None       # never pending
    assert session.plan is plans["good"] and session.status is PlanStatus.DEGRADED   # kept until the replan
    # the replan for the old limits is dropped; the next one is due at once, on the restricted line
    assert session.install(in_flight, result(PlanStatus.OK, plans["good"])).kind is ReplanOutcomeKind.DROPPED
    request = session.next_replan(200.5).request
    assert request is not None and request.journey == restricted
    limits = request.sim.profile.speed_limit_mps(np.array([54_000.0, 56_000.0, 57_100.0, 58_000.0]))
    assert limits[1] == pytest.approx(TSR.limit_mps) and limits[2] == pytest.approx(TSR.limit_mps)  # train length
    assert limits[0] > TSR.limit_mps and limits[3] > TSR.limit_mps
    assert session.sim is request.sim                                    # the current journey's simulator
    problem = session.problem_for(request)
    plan = Plan.from_command(problem, feasible_start(problem).u)
    assert plan.residuals.max_overspeed_mps <= 1e-9                      # obeys it
    assert session.install(request, result(PlanStatus.OK, plan)).installed
    assert session.status is PlanStatus.OK
    out = session.plan_output()
    crossing = (out.plan.start_m < TSR.end_m) & (out.plan.end_m > TSR.start_m)
    assert np.all(out.segment_limit_mps[crossing] <= TSR.limit_mps + 1e-12)
    # lifted again: the same rule
    assert session.receive_journey(JOURNEY).accepted and session.journey == JOURNEY


def test_a_restriction_is_taken_even_when_the_schedule_can_no_longer_be_kept(bundled, plans):
    session = with_plan(bundled, plans)
    slow = dataclasses.replace(JOURNEY, restrictions=(SpeedRestriction(52_500.0, 59_500.0, kmh_to_mps(40.0)),))
    assert session.minimum_running_time_s(slow.origin_m, slow.destination_m, slow.restrictions) > \
        slow.arrival_s - slow.departure_s                                 # 40 km/h over 7 km: too slow
    assert session.receive_journey(slow).accepted and session.journey == slow
    # a new journey (another id) under the same restriction is checked against its schedule as before
    other = dataclasses.replace(slow, journey_id="other")
    verdict = session.receive_journey(other)
    assert not verdict.accepted and "under the minimum running time" in verdict.reason


# -- clock faults ---------------------------------------------------------------------------------
def test_a_clock_jump_drops_the_sample_and_the_replan_in_flight_and_a_replan_on_the_new_clock_is_due(bundled, plans):
    session = with_plan(bundled, plans)
    on_plan(session, plans["good"], 55_000.0)
    in_flight = session.next_replan(1e6).request          # the period has passed: a warm replan
    assert in_flight is not None and in_flight.previous is plans["good"]
    session.clock_jumped(ClockJump(-3600.0, 12.0, "/clock"))
    assert session.sample is None and session.status is PlanStatus.DEGRADED
    assert session.reason.startswith("/clock jumped back by 3600.0 s (to 12.0 s): replanning on the new clock")
    snap = session.diagnostics(12.0)
    assert snap.level is DiagnosticLevel.WARN and snap.values["clock_jumps"] == "1"
    assert "jumped back by 3600.0 s" in snap.message and "jumped back" in snap.values["last_clock_jump"]
    # the replan decided before the jump is made from a state on the old clock: never installed
    outcome = session.install(in_flight, result(PlanStatus.OK, plans["longer"]))
    assert outcome.kind is ReplanOutcomeKind.DROPPED and "clock jumped" in outcome.reason
    assert session.plan is plans["good"]
    assert session.next_replan(12.0).reason is ReplanReason.NO_STATE
    # the first state on the new clock is taken, although it is stamped before the last one
    assert session.receive_state(55_000.0, 50.0, 12.0, clock_s=12.0).accepted
    fresh = session.next_replan(12.5).request
    assert fresh is not None and fresh.reason is ReplanReason.CLOCK and fresh.previous is plans["good"]
    assert fresh.sample.time_s == 12.0 and fresh.clock_epoch == 1
    assert session.install(fresh, result(PlanStatus.OK, plans["longer"])).installed
    assert session.status is PlanStatus.OK and session.next_replan(13.0).reason is not ReplanReason.CLOCK
    snap = session.diagnostics(13.0)
    assert "jumped" not in snap.message and snap.values["clock_jumps"] == "1"


def test_a_failed_replan_from_before_a_clock_jump_changes_nothing(bundled, plans):
    session = with_plan(bundled, plans)
    on_plan(session, plans["good"], 55_000.0)
    in_flight = session.next_replan(1e6).request
    session.clock_jumped(ClockJump(3600.0, 5000.0, "the system clock"))
    outcome = session.fail(in_flight, "replan failed: boom")
    assert outcome.kind is ReplanOutcomeKind.DROPPED and session.plan is plans["good"]
    assert "forward by 3600.0 s" in session.reason


def test_a_state_stamped_ahead_of_the_clock_is_rejected_and_an_odd_one_does_not_hold_off_the_next(bundled):
    session = session_on(bundled["sim"])
    # a busy node's clock lags the stamps by seconds: taken
    assert session.receive_state(JOURNEY.origin_m, 0.0, 108.5, clock_s=100.0).accepted
    verdict = session.receive_state(JOURNEY.origin_m, 0.0, 3700.0, clock_s=100.0)
    assert not verdict.accepted and "3600.0 s ahead of the clock" in verdict.reason
    assert session.sample.time_s == 108.5 and session.rejections(InputKind.STATE).count == 1
    # a sample from before a clock jump back (stamped 60 s ahead): the next state on the clock replaces it
    assert session.receive_state(JOURNEY.origin_m, 0.0, 160.0, clock_s=100.0).accepted
    assert session.receive_state(JOURNEY.origin_m, 0.0, 101.0, clock_s=101.0).accepted
    assert session.sample.time_s == 101.0
    # but a state going back while the last one is on the clock is still refused
    assert not session.receive_state(JOURNEY.origin_m, 0.0, 100.5, clock_s=101.0).accepted


def test_a_train_past_its_scheduled_arrival_gets_the_fastest_plan_not_a_failure(bundled):
    session = session_on(bundled["sim"])
    session.receive_state(55_000.0, 40.0, JOURNEY.arrival_s + 600.0)   # held (or its clock jumped) past arrival
    outcome = session.run_replan(first_request(session, JOURNEY.arrival_s + 600.0))
    assert outcome.installed and session.status is PlanStatus.INFEASIBLE, outcome
    assert session.plan.start_time_s == JOURNEY.arrival_s + 600.0 and "cannot arrive" in session.reason


def test_a_session_for_the_next_leg_is_ready_at_once_and_knows_when_the_train_has_arrived(bundled):
    first = session_on(bundled["sim"])
    nxt = ReplanSession(bundled["sim"], LONGER, SETTINGS, prepared=first.warm_up)
    assert nxt.ready and nxt.warm_up is first.warm_up and nxt.reason == "no plan yet"
    assert nxt.next_replan(0.0).reason is ReplanReason.NO_STATE   # not PREPARING
    assert not first.arrived()                                     # no sample yet
    first.receive_state(JOURNEY.destination_m - 49.0, 0.5, 400.0)
    assert not first.arrived()                                     # still moving
    first.receive_state(JOURNEY.destination_m - 49.0, 0.0, 401.0)
    assert first.arrived()
    assert not ReplanSession(bundled["sim"], JOURNEY, SETTINGS).ready   # without: preparing


# -- low adhesion and passing windows ------------------------------------------------------------
def test_adhesion_and_windows_on_the_current_journey_are_taken_at_once(bundled, plans):
    from train_advisory.model.journey import PASSING_MIN_SPEED_MPS, TimingWindow
    from train_advisory.model.zones import LowAdhesion

    session = with_plan(bundled, plans)
    on_plan(session, plans["good"], 55_000.0)
    wet = dataclasses.replace(JOURNEY, low_adhesion=(LowAdhesion(57_000.0, 58_000.0, 0.05),),
                              timing_points=(TimingWindow(54_000.0, None, 300.0, min_speed_mps=PASSING_MIN_SPEED_MPS),
                                             TimingWindow(58_500.0, 250.0, None,
                                                          min_speed_mps=PASSING_MIN_SPEED_MPS)))
    verdict = session.receive_journey(wet)
    assert verdict.accepted and "low-adhesion stretches changed (1 in force)" in verdict.reason
    assert "passing windows changed (2 in force)" in verdict.reason
    assert session.journey == wet and session.pending_journey is None and session.status is PlanStatus.DEGRADED
    request = session.next_replan(200.5).request
    assert request is not None and request.journey == wet
    cells = request.sim.profile.cells
    from train_advisory.model.track_profile import ADHESION_FORCE_N, cell_at
    cap = 0.05 * request.sim.train.adhesive_weight_n
    assert cells[cell_at(cells, 57_500.0), ADHESION_FORCE_N] == pytest.approx(cap)     # the wetter line
    assert math.isinf(cells[cell_at(cells, 56_000.0), ADHESION_FORCE_N])
    # the problem from the train at 55 km: the window behind it is dropped, the one ahead kept
    problem = session.problem_for(request)
    assert [w.position_m for w in problem.timing_points] == [58_500.0]
    advice = session.advice(200.5)
    assert advice.next_window is not None and advice.next_window.position_m == 58_500.0

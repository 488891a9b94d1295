"""Low-adhesion stretches and passing windows of a journey target (what the replanner takes from a
journey file or /journey): every bad one named, the windows still ahead planned, and the ragged
arrays of a Journey message named by field."""

from __future__ import annotations

import dataclasses
import math

import pytest

from train_advisory.errors import InputError
from train_advisory.model.journey import PASSING_MIN_SPEED_MPS, TimingWindow
from train_advisory.model.line import Chainage, Direction
from train_advisory.model.zones import LowAdhesion
from train_advisory.onboard.session_types import JourneyTarget

TARGET = JourneyTarget("j", 51_900.0, 131_000.0, 0.0, 1140.0, "lgv_rhin_rhone_est", "tgv_dasye")
LENGTH_M = 137_500.0


@pytest.mark.parametrize("changes, problem", [
    ({"low_adhesion": (LowAdhesion(2000.0, 1000.0, 0.1),)}, "reversed or empty"),
    ({"low_adhesion": (LowAdhesion(137_000.0, 138_000.0, 0.1),)}, "outside the line"),
    ({"low_adhesion": (LowAdhesion(1000.0, 3000.0, 0.1), LowAdhesion(2000.0, 4000.0, 0.1))}, "overlaps"),
    ({"low_adhesion": (LowAdhesion(math.nan, 3000.0, 0.1),)}, "not finite"),
    ({"low_adhesion": (LowAdhesion(1000.0, 3000.0, math.nan),)}, "adhesion nan is outside (0, 0.5]"),
    ({"low_adhesion": (LowAdhesion(1000.0, 3000.0, 0.7),)}, "adhesion 0.7 is outside (0, 0.5]"),
    ({"timing_points": (TimingWindow(40_000.0, 100.0, 200.0),)}, "is not between origin_m"),
    ({"timing_points": (TimingWindow(90_000.0, 100.0, 200.0), TimingWindow(80_000.0, 300.0, 400.0))},
     "is not after the one before it"),
    ({"timing_points": (TimingWindow(90_000.0, 300.0, 200.0),)}, "latest 200 s is before earliest 300 s"),
    ({"timing_points": (TimingWindow(90_000.0, None, None),)}, "give a finite earliest or latest time"),
    ({"timing_points": (TimingWindow(math.nan, 100.0, 200.0),)}, "position is not finite"),
    ({"timing_points": (TimingWindow(90_000.0, math.inf, None),)}, "give a finite earliest or latest time"),
])
def test_bad_constraints_of_a_target_are_named(changes, problem):
    why = dataclasses.replace(TARGET, **changes).invalid_reason(LENGTH_M)
    assert why is not None and problem in why, why


def test_good_constraints_pass():
    target = dataclasses.replace(TARGET, low_adhesion=(LowAdhesion(100_000.0, 102_000.0, 0.05),),
                                 timing_points=(TimingWindow(95_000.0, 600.0, 640.0,
                                                             min_speed_mps=PASSING_MIN_SPEED_MPS),))
    assert target.invalid_reason(LENGTH_M) is None


def test_journey_message_arrays_are_converted_and_ragged_ones_named():
    msg_mod = pytest.importorskip("train_advisory_msgs.msg")
    from train_advisory.ros.replanner_node import journey_target

    back = Chainage(Direction.DECREASING, LENGTH_M)      # a run towards decreasing chainage
    msg = msg_mod.Journey(journey_id="j", line_id="l", train_id="t", origin_m=131_000.0, destination_m=51_900.0,
                          departure_time_s=0.0, scheduled_arrival_time_s=1140.0,
                          timing_point_position_m=[95_000.0], timing_point_earliest_s=[math.nan],
                          timing_point_latest_s=[700.0], low_adhesion_start_m=[100_000.0],
                          low_adhesion_end_m=[102_000.0], low_adhesion_coefficient=[0.05])
    target = journey_target(msg, back)
    (w,) = target.timing_points
    assert w.position_m == LENGTH_M - 95_000.0 and w.earliest_s is None and w.latest_s == 700.0
    assert w.min_speed_mps == PASSING_MIN_SPEED_MPS
    (z,) = target.low_adhesion
    assert (z.start_m, z.end_m, z.adhesion) == (LENGTH_M - 102_000.0, LENGTH_M - 100_000.0, 0.05)
    for field, values in (("timing_point_latest_s", []), ("timing_point_earliest_s", [1.0, 2.0]),
                          ("low_adhesion_end_m", []), ("low_adhesion_coefficient", [0.1, 0.1])):
        bad = msg_mod.Journey(**{f: getattr(msg, f) for f in msg.get_fields_and_field_types()})
        setattr(bad, field, values)
        with pytest.raises(InputError) as err:
            journey_target(bad, back)
        assert err.value.field == field and "one per" in err.value.problem


def test_the_advice_coasts_through_a_neutral_section_and_names_it():
    import numpy as np
    from factories import flat_line, simple_train

    from train_advisory.model.zones import LineZones, Span
    from train_advisory.onboard.advice import advice
    from train_advisory.planning.plan import Plan
    from train_advisory.planning.problem import JourneyProblem
    from train_advisory.sim.simulator import Simulator

    line = dataclasses.replace(flat_line(20_000.0), zones=LineZones(neutral_sections=(Span(6000.0, 6300.0),)))
    problem = JourneyProblem(Simulator(line, simple_train()), 0.0, 15_000.0, 600.0)
    u = np.array([1.0] * 40 + [0.5] * 20 + [0.0] * 10 + [-0.6] * 5)
    plan = Plan.from_command(problem, u)
    kinds = [(p.kind, round(p.start_m), round(p.end_m), p.note) for p in plan.phases]
    assert ("coast", 6000, 6500, "coast through the neutral section at km 6.0") in kinds   # head in to tail out
    before = advice(plan, 5500.0, plan.speed_at(5500.0), plan.time_at(5500.0))
    assert before.action == "accelerate" and before.next_action == "coast" and before.next_change_m == 6000.0
    assert before.notice == "coast through the neutral section at km 6.0"
    inside = advice(plan, 6200.0, plan.speed_at(6200.0), plan.time_at(6200.0))
    assert inside.action == "coast" and inside.u == 0.0 and inside.notice.endswith("km 6.0")
    after = advice(plan, 7000.0, plan.speed_at(7000.0), plan.time_at(7000.0))
    assert after.notice == "" and after.u == 1.0

"""Both directions: a journey towards decreasing chainage runs on the line as
travelled (mirrored); forward and return runs over a symmetric line agree; a return run over
the bundled line stops where it should, never over the limit; positions come back as chainage."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tests.factories import simple_train
from train_advisory.errors import InputError
from train_advisory.io import resources as bundled
from train_advisory.io.command_file import load_command_file
from train_advisory.io.journey_file import load_journey
from train_advisory.model.command import SegmentCommand
from train_advisory.model.journey import route_between
from train_advisory.model.line import Chainage, CurveSection, Direction, Line, Station, StepProfile, Tunnel
from train_advisory.model.wind import WindProfile
from train_advisory.planning.feasible_start import feasible_start
from train_advisory.planning.minimum_time import minimum_time_run
from train_advisory.planning.plan import Plan
from train_advisory.planning.problem import JourneyProblem
from train_advisory.planning.timetable import resolve_running_time, timetable_run
from train_advisory.sim.simulator import Simulator
from train_advisory.units import kmh_to_mps

L = 30_000.0


def symmetric_line() -> Line:
    """A line that is the same seen from either end: a climb then the mirror descent, limits,
    curves and tunnels placed symmetrically about the middle, a station at each end."""
    grad = StepProfile(np.array([0.0, 4_000.0, 9_000.0, 15_000.0, 21_000.0, 26_000.0]),
                       np.array([0.0, 0.012, 0.004, -0.004, -0.012, 0.0]))
    limits = StepProfile(np.array([0.0, 2_000.0, 12_000.0, 18_000.0, 28_000.0]),
                         kmh_to_mps(np.array([160.0, 300.0, 230.0, 300.0, 160.0])))
    curves = (CurveSection(6_000.0, 6_500.0, 0.0, 1 / 4000), CurveSection(6_500.0, 8_000.0, 1 / 4000, 1 / 4000),
              CurveSection(22_000.0, 23_500.0, 1 / 4000, 1 / 4000), CurveSection(23_500.0, 24_000.0, 1 / 4000, 0.0))
    tunnels = (Tunnel(10_000.0, 11_000.0, 60.0), Tunnel(19_000.0, 20_000.0, 60.0))
    return Line("sym", "symmetric test line", L, grad, limits, curves, tunnels,
                (Station("West", 500.0), Station("East", L - 500.0)))


def test_mirrored_line_is_the_line_seen_from_the_other_end():
    line = bundled.journey_setup()[1]
    back = line.in_direction(Direction.DECREASING)
    assert back.direction is Direction.DECREASING and back.length_m == line.length_m
    assert line.in_direction(Direction.INCREASING) is line
    x = np.linspace(1.0, line.length_m - 1.0, 2001)          # run positions of the return run
    chain = line.length_m - x
    np.testing.assert_allclose(back.gradients(x), -line.gradients(chain))      # uphill becomes downhill
    np.testing.assert_allclose(back.speed_limits(x), line.speed_limits(chain))
    np.testing.assert_allclose(back.curvature_per_m(x), line.curvature_per_m(chain), atol=1e-15)
    np.testing.assert_allclose(back.altitude_m(x), line.altitude_m(chain), atol=1e-6)   # the same ground
    assert [s.name for s in back.stations] == [s.name for s in reversed(line.stations)]
    for st in back.stations:
        assert back.chainage.chainage_m(st.position_m) == pytest.approx(line.station(st.name).position_m)
    twice = back.in_direction(Direction.INCREASING)
    on_line = line.gradients.starts_m < line.length_m
    np.testing.assert_allclose(twice.gradients.starts_m, line.gradients.starts_m[on_line])
    np.testing.assert_allclose(twice.gradients.values, line.gradients.values[on_line])
    assert twice.curves == line.curves and twice.tunnels == line.tunnels


def test_chainage_is_its_own_inverse_and_routes_follow_the_order_of_the_places():
    ch = Chainage(Direction.DECREASING, 1000.0)
    assert ch.chainage_m(ch.position_m(250.0)) == 250.0 and ch.position_m(250.0) == 750.0
    assert ch.interval_m(900.0, 800.0) == (100.0, 200.0)
    line = symmetric_line()
    there, back = route_between(line, "West", "East"), route_between(line, "East", "West")
    assert there.direction is Direction.INCREASING and back.direction is Direction.DECREASING
    assert back.origin_m < back.destination_m                     # run positions always increase
    assert (back.origin_chainage_m, back.destination_chainage_m) == (L - 500.0, 500.0)
    with pytest.raises(InputError, match="is the origin"):
        route_between(line, "East", str(L - 500.0))


def test_forward_and_return_runs_over_a_symmetric_line_agree():
    line, train = symmetric_line(), simple_train()
    runs = {}
    for a, b in (("West", "East"), ("East", "West")):
        route = route_between(line, a, b)
        sim = Simulator(route.line, train)
        fastest = minimum_time_run(sim, route.origin_m, route.destination_m)
        timetable = timetable_run(sim, route.origin_m, route.destination_m, 1.1 * fastest.running_time_s)
        runs[a] = (fastest.trajectory, timetable.trajectory, route)
    for k in (0, 1):
        fwd, ret = runs["West"][k], runs["East"][k]
        assert ret.running_time_s == pytest.approx(fwd.running_time_s, abs=1e-6)
        assert ret.net_energy_j == pytest.approx(fwd.net_energy_j, rel=1e-9)
        assert ret.status == fwd.status == "stopped"
        np.testing.assert_allclose(ret.speed_mps, fwd.speed_mps, atol=1e-9)
    # the return run ends at the West platform, in chainage
    fastest_back, _, route = runs["East"]
    assert route.line.chainage.chainage_m(fastest_back.final_position_m) == pytest.approx(500.0, abs=1.0)


def test_a_wind_along_the_chainage_is_a_headwind_for_the_return_run():
    line, train = symmetric_line(), simple_train()
    wind = WindProfile.from_arrays([0.0, L], [8.0, 8.0])            # + along increasing chainage
    energy = {}
    for a, b in (("West", "East"), ("East", "West")):
        route = route_between(line, a, b)
        u = np.full(int(np.ceil((route.destination_m - route.origin_m) / 500.0)), 0.6)
        run = Simulator(route.line, train, wind).run(SegmentCommand(route.origin_m, 500.0, u), route.origin_m)
        calm = Simulator(route.line, train).run(SegmentCommand(route.origin_m, 500.0, u), route.origin_m)
        energy[a] = run.net_energy_j - calm.net_energy_j
    assert energy["West"] < 0 < energy["East"]                      # tailwind there, headwind back
    assert energy["East"] > 0.5 * abs(energy["West"])


def test_a_return_run_over_the_bundled_line_stops_at_besancon_never_over_the_limit():
    journey = load_journey(bundled.config_dir() / "journeys" / "belfort_besancon.yaml")
    _, line, train = bundled.journey_setup()
    route = journey.route(line)
    assert route.direction is Direction.DECREASING
    sim = Simulator(route.line, train)
    fastest = minimum_time_run(sim, route.origin_m, route.destination_m)
    traj = fastest.trajectory
    assert traj.status == "stopped" and traj.max_overspeed_mps <= 1e-9
    assert route.line.chainage.chainage_m(traj.final_position_m) == pytest.approx(
        line.station("Besancon Franche-Comte TGV").position_m, abs=1.0)
    # the scheduled time keeps a usual margin over the minimum this way too
    margin = journey.scheduled_running_time_s / fastest.running_time_s - 1
    assert 0.05 <= margin <= 0.12, margin
    # the return run's energy differs from the outward run's: the line climbs towards Belfort
    out = Simulator(line, train)
    outward = minimum_time_run(out, line.station("Besancon Franche-Comte TGV").position_m,
                               line.station("Belfort-Montbeliard TGV").position_m).trajectory
    assert abs(outward.net_energy_j / traj.net_energy_j - 1) > 0.02
    # a plan of the return run, written in chainage, reads back as the same command
    scheduled = resolve_running_time(sim, route.origin_m, route.destination_m,
                                     running_time_s=journey.scheduled_running_time_s)
    problem = JourneyProblem(sim, route.origin_m, route.destination_m, scheduled.running_time_s,
                             segment_length_m=1000.0)
    start = feasible_start(problem)
    plan = Plan.from_command(problem, start.u)
    doc = plan.to_dict()
    assert doc["direction"] == "decreasing"
    assert doc["origin_m"] == pytest.approx(131_000.0) and doc["destination_m"] == pytest.approx(51_900.0)
    starts = [s["start_m"] for s in doc["segments"]]
    assert starts[0] == pytest.approx(131_000.0) and np.all(np.diff(starts) < 0)
    assert all(row[1] > row[2] for row in plan.csv_rows())           # plan.csv: chainage, decreasing


def test_a_plan_file_reads_back_in_its_direction_only(tmp_path):
    _, line, train = bundled.journey_setup()
    route = route_between(line, "Belfort-Montbeliard TGV", "Besancon Franche-Comte TGV")
    sim = Simulator(route.line, train)
    problem = JourneyProblem(sim, route.origin_m, route.destination_m, 1300.0, segment_length_m=2000.0)
    plan = Plan.from_command(problem, feasible_start(problem).u)
    path = tmp_path / "plan.json"
    plan.write_json(path)
    back = load_command_file(path, route.line.chainage)
    assert back.start_m == pytest.approx(problem.segment_origin_m) and back.segment_length_m == pytest.approx(2000.0)
    np.testing.assert_allclose(back.u, plan.u, atol=1e-5)
    with pytest.raises(InputError, match="direction: the plan runs towards decreasing chainage, the journey "
                                         "towards increasing"):
        load_command_file(path, line.chainage)
    doc = json.loads(path.read_text())
    doc["direction"] = "sideways"
    path.write_text(json.dumps(doc))
    with pytest.raises(InputError, match="direction.*must be one of increasing, decreasing"):
        load_command_file(path, route.line.chainage)
    doc["direction"] = "decreasing"
    doc["segments"][1]["end_m"], doc["segments"][1]["start_m"] = doc["segments"][1]["start_m"], \
        doc["segments"][1]["end_m"]
    path.write_text(json.dumps(doc))
    with pytest.raises(InputError, match=r"segments\[1\].*must be less than start_m"):
        load_command_file(path, route.line.chainage)

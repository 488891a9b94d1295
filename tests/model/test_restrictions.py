"""Temporary speed restrictions: in journey files and on the command line, in the
line's chainage; the limit is the lower one wherever a restriction applies, for the whole train,
in both directions."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from train_advisory.app.cli.common import parse_restriction
from train_advisory.errors import InputError
from train_advisory.io import resources as bundled
from train_advisory.io.journey_file import load_journey
from train_advisory.model.line import Direction, SpeedRestriction
from train_advisory.planning.feasible_start import feasible_start
from train_advisory.planning.minimum_time import minimum_time_run
from train_advisory.planning.plan import Plan
from train_advisory.planning.problem import JourneyProblem
from train_advisory.sim.simulator import Simulator
from train_advisory.units import kmh_to_mps

TSR = {"start_m": 90_000.0, "end_m": 93_000.0, "limit_kmh": 100.0}


def _journey_file(tmp_path, name="besancon_belfort.yaml", **changes):
    data = yaml.safe_load((bundled.config_dir() / "journeys" / name).read_text())
    data.update(changes)
    path = tmp_path / "journey.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_restrictions_lower_the_limit_only_where_they_apply():
    _, line, _ = bundled.journey_setup()
    r = line.with_restrictions([SpeedRestriction(60_000.0, 62_000.0, 22.0), SpeedRestriction(61_000.0, 64_000.0, 30.0),
                                SpeedRestriction(10_000.0, 11_000.0, 200.0)])          # above the line's: no effect
    s = np.array([59_999.0, 60_000.0, 61_500.0, 62_500.0, 63_999.0, 64_000.0, 10_500.0])
    got = r.speed_limits(s)
    base = line.speed_limits(s)
    np.testing.assert_allclose(got, [base[0], 22.0, 22.0, 30.0, 30.0, base[5], base[6]])
    assert np.all(np.diff(r.speed_limits.values) != 0.0)                 # equal neighbours merged
    assert line.with_restrictions([]) is line


def test_a_journey_file_restriction_holds_for_the_whole_train_in_both_directions(tmp_path):
    _, line, train = bundled.journey_setup()
    for name in ("besancon_belfort.yaml", "belfort_besancon.yaml"):
        journey = load_journey(_journey_file(tmp_path, name, temporary_speed_restrictions=[TSR]))
        assert journey.restrictions == (SpeedRestriction(90_000.0, 93_000.0, kmh_to_mps(100.0)),)
        route = journey.route(line)
        sim = Simulator(route.line, train)
        traj = minimum_time_run(sim, route.origin_m, route.destination_m).trajectory
        assert traj.status == "stopped" and traj.max_overspeed_mps <= 1e-9
        chain = route.line.chainage.chainage_m(traj.position_m)
        # the head is under the limit from the restriction's first metre until the tail has left it
        a, b = (90_000.0, 93_000.0 + train.length_m) if route.direction is Direction.INCREASING else \
            (90_000.0 - train.length_m, 93_000.0)
        inside = (chain >= a + 1.0) & (chain <= b - 1.0)
        assert inside.sum() > 10 and np.max(traj.speed_mps[inside]) <= kmh_to_mps(100.0) + 1e-6
        # and faster than that elsewhere (it is a restriction, not the line's limit)
        assert np.max(traj.speed_mps[~inside]) > kmh_to_mps(250.0)
        # a plan's command obeys it too
        problem = JourneyProblem(sim, route.origin_m, route.destination_m, 1.15 * traj.running_time_s)
        plan = Plan.from_command(problem, feasible_start(problem).u)
        assert plan.residuals.max_overspeed_mps <= 1e-9


@pytest.mark.parametrize("entry, field, fragment", [
    ({"start_m": 93_000.0, "end_m": 90_000.0, "limit_kmh": 100.0}, "temporary_speed_restrictions[0].end_m",
     "must be greater than start_m 93000"),
    ({"start_m": 90_000.0, "end_m": 93_000.0, "limit_kmh": 2.0}, "temporary_speed_restrictions[0].limit_kmh",
     "must be >= 5"),
    ({"start_m": 90_000.0, "end_m": 93_000.0}, "temporary_speed_restrictions[0].limit_kmh", "missing key"),
    ({"start_m": 90_000.0, "end_m": 93_000.0, "limit_kmh": "80 km/h"}, "temporary_speed_restrictions[0].limit_kmh",
     "must be a number"),
    ({"start_m": 90_000.0, "end_m": 93_000.0, "limit_kmh": 80.0, "limit_mps": 20.0},
     "temporary_speed_restrictions[0]", "limit_mps"),
])
def test_a_bad_restriction_in_a_journey_file_is_named(tmp_path, entry, field, fragment):
    path = _journey_file(tmp_path, temporary_speed_restrictions=[TSR, entry][1:])
    with pytest.raises(InputError) as err:
        load_journey(path)
    assert err.value.source == str(path) and err.value.field.startswith(field), (err.value.field, field)
    assert fragment in str(err.value)


def test_a_restriction_off_the_line_is_named_when_the_journey_is_routed(tmp_path):
    _, line, _ = bundled.journey_setup()
    path = _journey_file(tmp_path, temporary_speed_restrictions=[TSR, {**TSR, "end_m": 140_000.0}])
    journey = load_journey(path)
    with pytest.raises(InputError, match=r"temporary_speed_restrictions\[1\]: 90000 to 140000 m is not a stretch"):
        journey.route(line)


@pytest.mark.parametrize("text, fragment", [
    ("90000:93000", "must be START_M:END_M:KMH (three numbers)"),
    ("a:b:c", "must be START_M:END_M:KMH"),
    ("93000:90000:80", "END_M 90000 must be greater than START_M 93000"),
    ("90000:93000:1", "must be >= 5 km/h"),
    ("90000:93000:nan", "must be a finite number"),
    ("-5:93000:80", "must be >= 0 m"),
])
def test_a_bad_command_line_restriction_is_named(text, fragment):
    with pytest.raises(InputError) as err:
        parse_restriction(text)
    assert err.value.source == "--restriction" and fragment in str(err.value), str(err.value)


def test_a_command_line_restriction_reads_in_chainage_and_km_per_hour():
    assert parse_restriction("90000:93000:80") == SpeedRestriction(90_000.0, 93_000.0, kmh_to_mps(80.0))

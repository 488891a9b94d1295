"""Line zones, low adhesion and passing windows from files: loaded to SI in the direction of
travel, and every bad entry named (file, key, problem)."""

from __future__ import annotations

import math

import pytest
import yaml

from train_advisory.errors import InputError
from train_advisory.io import resources as bundled
from train_advisory.io.config_files import load_line, load_train, save_train
from train_advisory.io.journey_file import load_journey
from train_advisory.model.journey import Journey, PassingWindow
from train_advisory.model.line import Direction
from train_advisory.planning.timetable import check_passing_windows, resolve_running_time
from train_advisory.sim.simulator import Simulator

LINE = yaml.safe_load(bundled.line_path("lgv_rhin_rhone_est").read_text())
TRAIN = yaml.safe_load(bundled.train_path("tgv_dasye").read_text())
JOURNEY = yaml.safe_load(bundled.journey_path().read_text())
ZONES = {"neutral_sections": [[70000, 70400], [110000, 110400]], "regeneration_off": [[125000, 131000]],
         "power_limits": [[90000, 95000, 8000]]}


def _write(tmp_path, name, data):
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data))
    return path


def test_line_zones_load_and_turn_round_with_the_line(tmp_path):
    line = load_line(_write(tmp_path, "line.yaml", {**LINE, **ZONES}))
    z = line.zones
    assert [(s.start_m, s.end_m) for s in z.neutral_sections] == [(70000, 70400), (110000, 110400)]
    assert z.power_limits[0].max_power_w == 8e6            # kW in the file, W inside
    back = line.in_direction(Direction.DECREASING).zones
    assert [(s.start_m, s.end_m) for s in back.neutral_sections] == [(27100, 27500), (67100, 67500)]
    assert back.regeneration_off[0].start_m == 137500 - 131000
    assert line.in_direction(Direction.DECREASING).in_direction(Direction.INCREASING).zones == z


@pytest.mark.parametrize("key, rows, where, problem", [
    ("neutral_sections", [[70400, 70000]], "neutral_sections[0]", "must be greater than start_m"),
    ("neutral_sections", [[137000, 138000]], "neutral_sections[0][1] (end_m)", "beyond length_m"),
    ("neutral_sections", [[70000, 70400], [70300, 70600]], "neutral_sections[1]", "overlaps"),
    ("neutral_sections", [[math.nan, 70400]], "neutral_sections[0][0] (start_m)", "finite"),
    ("regeneration_off", [[100, 200, 300]], "regeneration_off[0]", "list of 2 values"),
    ("power_limits", [[100, 200]], "power_limits[0]", "list of 3 values"),
    ("power_limits", [[100, 200, 0]], "power_limits[0][2] (max_power_kw)", "must be > 0"),
    ("power_limits", [[100, 200, math.inf]], "power_limits[0][2] (max_power_kw)", "finite"),
])
def test_bad_line_zones_are_named(tmp_path, key, rows, where, problem):
    path = _write(tmp_path, "line.yaml", {**LINE, key: rows})
    with pytest.raises(InputError) as err:
        load_line(path)
    assert err.value.source == str(path) and err.value.field == where and problem in err.value.problem


def test_train_pantographs_and_adhesive_mass(tmp_path):
    data = {**TRAIN, "pantograph_offsets_m": [150.0, 50.0], "adhesive_mass_kg": 200000}
    train = load_train(_write(tmp_path, "train.yaml", data))
    assert train.pantograph_offsets_m == (50.0, 150.0) and train.adhesive_mass_kg == 200000
    save_train(train, tmp_path / "again.yaml")
    assert load_train(tmp_path / "again.yaml") == train
    for key, value, problem in (("pantograph_offsets_m", [250.0], "must be <="),
                                ("pantograph_offsets_m", [], "list of 1 to"),
                                ("adhesive_mass_kg", 1e7, "must be <="), ("adhesive_mass_kg", 0, "must be > 0")):
        with pytest.raises(InputError) as err:
            load_train(_write(tmp_path, "bad.yaml", {**TRAIN, key: value}))
        assert key in err.value.field and problem in err.value.problem


def test_journey_low_adhesion_and_windows_load(tmp_path):
    data = {**JOURNEY, "low_adhesion": [{"start_m": 100000, "end_m": 102000, "adhesion": 0.05}],
            "passing_windows": [{"position_m": 95000, "earliest_s": 560, "latest_s": 600}]}
    journey = load_journey(_write(tmp_path, "j.yaml", data))
    assert journey.low_adhesion[0].adhesion == 0.05
    route = journey.route(load_line(bundled.line_path("lgv_rhin_rhone_est")))
    assert route.line.zones.low_adhesion[0].start_m == 100000
    (window,) = journey.timing_windows(route, departure_s=1000.0)
    assert (window.position_m, window.earliest_s, window.latest_s) == (95000, 1560, 1600)
    assert window.min_speed_mps > 0          # passed without stopping


@pytest.mark.parametrize("key, rows, where, problem", [
    ("low_adhesion", [{"start_m": 2000, "end_m": 1000, "adhesion": 0.05}], "low_adhesion[0].end_m", "greater"),
    ("low_adhesion", [{"start_m": 1000, "end_m": 2000, "adhesion": 0.0}], "low_adhesion[0].adhesion", "> 0"),
    ("low_adhesion", [{"start_m": 1000, "end_m": 2000, "adhesion": 0.6}], "low_adhesion[0].adhesion", "<= 0.5"),
    ("low_adhesion", [{"start_m": 1000, "end_m": 2000, "adhesion": math.nan}], "low_adhesion[0].adhesion", "finite"),
    ("low_adhesion", [{"start_m": 1000, "end_m": 2000, "adhesion": 0.1},
                      {"start_m": 1500, "end_m": 2500, "adhesion": 0.1}], "low_adhesion[1].start_m", "overlaps"),
    ("passing_windows", [{"position_m": 95000}], "passing_windows[0].latest_s", "earliest_s, latest_s"),
    ("passing_windows", [{"position_m": 95000, "earliest_s": 600, "latest_s": 560}], "passing_windows[0].latest_s",
     "before earliest_s"),
    ("passing_windows", [{"position_m": 95000, "latest_s": math.nan}], "passing_windows[0].latest_s", "finite"),
    ("passing_windows", [{"position_m": 95000, "at_s": 5}], "passing_windows[0]", "unknown key"),
])
def test_bad_journey_entries_are_named(tmp_path, key, rows, where, problem):
    path = _write(tmp_path, "j.yaml", {**JOURNEY, key: rows})
    with pytest.raises(InputError) as err:
        load_journey(path)
    assert err.value.source == str(path) and where in str(err.value.field) and problem in err.value.problem


def test_stretches_and_windows_off_the_journey_are_named(tmp_path):
    line = load_line(bundled.line_path("lgv_rhin_rhone_est"))
    journey = load_journey(_write(tmp_path, "j.yaml", {**JOURNEY, "low_adhesion": [
        {"start_m": 137000, "end_m": 139000, "adhesion": 0.1}]}))
    with pytest.raises(InputError) as err:
        journey.route(line)
    assert err.value.field == "low_adhesion" and "outside the line" in err.value.problem
    journey = Journey(**{**journey.__dict__, "low_adhesion": (),
                         "passing_windows": (PassingWindow(20000.0, 100.0, 200.0),)})
    with pytest.raises(InputError) as err:
        journey.timing_windows(journey.route(line))
    assert err.value.field == "passing_windows[0].position_m" and "not between the origin" in err.value.problem


def test_a_window_no_run_can_meet_is_named():
    line = load_line(bundled.line_path("lgv_rhin_rhone_est"))
    train = load_train(bundled.train_path("tgv_dasye"))
    journey = load_journey(bundled.journey_path())
    route = journey.route(line)
    sim = Simulator(route.line, train)
    scheduled = resolve_running_time(sim, route.origin_m, route.destination_m, running_time_s=1140.0)
    too_soon = Journey(**{**journey.__dict__, "passing_windows": (PassingWindow(95000.0, None, 200.0),)})
    with pytest.raises(InputError) as err:
        check_passing_windows(too_soon.timing_windows(route), scheduled.minimum_time, 1140.0, "j.yaml",
                              route.line.chainage)
    assert err.value.field == "passing_windows[0]" and "the fastest run passes 95000 m" in err.value.problem
    too_late = Journey(**{**journey.__dict__, "passing_windows": (PassingWindow(95000.0, 1100.0, None),)})
    with pytest.raises(InputError) as err:
        check_passing_windows(too_late.timing_windows(route), scheduled.minimum_time, 1140.0, "j.yaml",
                              route.line.chainage)
    assert err.value.field == "passing_windows[0]" and "which the fastest run needs" in err.value.problem
    fine = Journey(**{**journey.__dict__, "passing_windows": (PassingWindow(95000.0, 500.0, 700.0),)})
    check_passing_windows(fine.timing_windows(route), scheduled.minimum_time, 1140.0, "j.yaml", route.line.chainage)

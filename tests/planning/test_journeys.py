"""TTOBench journeys: stops with dwell, timing windows, planned leg by leg; the optimize CLI."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from train_advisory.errors import InputError
from train_advisory.io import resources as bundled
from train_advisory.io.ttobench import load_ttobench_journey, load_ttobench_track, load_ttobench_train
from train_advisory.planning.multi_stop import plan_legs
from train_advisory.planning.optimizer import OptimizerSettings
from train_advisory.sim.simulator import Simulator

TTO = bundled.config_dir() / "ttobench"
FEASIBLE = bundled.config_dir() / "journeys" / "stgallen_wil_two_legs.json"
ORIGINAL = TTO / "journeys" / "CH_StGallen_Wil_Journey_01.json"
EXE = Path(sys.executable).with_name("train-advisory")


@pytest.fixture(scope="module")
def flirt_sim():
    return Simulator(load_ttobench_track(TTO / "tracks" / "CH_StGallen_Wil.json"),
                     load_ttobench_train(TTO / "trains" / "CH_Stadler_FLIRT_TPF.json"))


def test_journey_is_split_into_legs_at_stops():
    journey = load_ttobench_journey(ORIGINAL)
    assert journey.track_id == "CH_StGallen_Wil"
    assert [(leg.origin_m, leg.destination_m) for leg in journey.legs] == [(0.0, 15000.0), (15000.0, 29556.1)]
    first, second = journey.legs
    assert (first.arrival_earliest_s, first.arrival_latest_s) == (620.0, 680.0)
    assert second.earliest_departure_s == 800.0 and first.next_departure_latest_s == 840.0
    assert first.timing_points[0].position_m == 12500.0
    assert first.timing_points[0].min_speed_mps == pytest.approx(10 / 3.6)
    assert first.timing_points[0].max_speed_mps is None


def test_every_timing_window_is_respected(flirt_sim):
    journey = load_ttobench_journey(FEASIBLE)
    legs = plan_legs(flirt_sim, journey, OptimizerSettings.load(bundled.config_dir() / "optimizer.yaml"))
    assert len(legs) == 2
    previous_arrival = None
    for lr in legs:
        traj = lr.result.trajectory
        assert lr.result.residuals.feasible
        assert lr.leg.arrival_earliest_s <= traj.arrival_time_s <= lr.leg.arrival_latest_s
        assert abs(traj.final_position_m - lr.leg.destination_m) <= 10.0
        t_pass, v_pass = lr.problem.passing(traj)
        for w, t, v in zip(lr.leg.timing_points, t_pass, v_pass):
            assert w.earliest_s <= t <= w.latest_s
            assert w.min_speed_mps is None or v >= w.min_speed_mps
        if previous_arrival is not None:
            assert lr.departure_s >= max(previous_arrival, lr.leg.earliest_departure_s)
        previous_arrival = traj.arrival_time_s
        assert traj.max_overspeed_mps <= 0.5 / 3.6


def test_an_impossible_window_is_refused_with_the_numbers(flirt_sim):
    journey = load_ttobench_journey(ORIGINAL)
    with pytest.raises(InputError) as info:
        plan_legs(flirt_sim, journey, OptimizerSettings.load(bundled.config_dir() / "optimizer.yaml"))
    assert str(ORIGINAL) in str(info.value)
    assert "passing 20000 m no earlier than 1200 s" in str(info.value)


def test_bad_journey_files(tmp_path):
    raw = json.loads(ORIGINAL.read_text())
    raw["timing points"]["values"][1] = [12500, 540, 480, 10, None]
    bad = tmp_path / "j.json"
    bad.write_text(json.dumps(raw))
    with pytest.raises(InputError, match=r"values\[1\]: upper time 480 s is before lower 540 s"):
        load_ttobench_journey(bad)
    raw["timing points"]["values"] = [[0, 0, 0, 0, 0], [500, 10, 20, None, None]]
    bad.write_text(json.dumps(raw))
    with pytest.raises(InputError, match="first and last timing points must be stops"):
        load_ttobench_journey(bad)


def run_cli(*args):
    return subprocess.run([str(EXE), *map(str, args)], capture_output=True, text=True, timeout=300,
                          env={**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"})


def test_optimize_cli_writes_the_plan_and_figures(tmp_path):
    proc = run_cli("optimize", "--from", "0", "--to", "Besancon Franche-Comte TGV", "--margin", "8", "--out",
                   tmp_path)
    assert proc.returncode == 0, proc.stderr
    plan = json.loads((tmp_path / "plan.json").read_text())
    totals = plan["totals"]
    for key in ("energy_kwh", "running_time_s", "arrival_time_error_s", "final_position_error_m",
                "final_speed_mps", "max_overspeed_mps", "baseline_energy_kwh", "saving_pct"):
        assert key in totals
    assert totals["feasible"] and totals["saving_pct"] > 0
    seg = plan["segments"][0]
    assert {"start_m", "end_m", "u", "speed_mps", "passing_time_s"} <= set(seg)
    assert plan["segments"][-1]["end_m"] == pytest.approx(51_900.0)
    for name in ("fig6_population.png", "fig7_speed_energy.png", "fig8_speed_altitude.png"):
        assert (tmp_path / name).stat().st_size > 10_000


def test_optimize_cli_on_a_ttobench_journey(tmp_path):
    proc = run_cli("optimize", "--journey", FEASIBLE, "--train", TTO / "trains" / "CH_Stadler_FLIRT_TPF.json",
                   "--out", tmp_path)
    assert proc.returncode == 0, proc.stderr
    plan = json.loads((tmp_path / "plan.json").read_text())
    assert plan["totals"]["feasible"] and len(plan["legs"]) == 2
    assert {s["leg"] for s in plan["segments"]} == {0, 1}
    assert (tmp_path / "fig7_speed_energy.png").is_file()


@pytest.mark.parametrize("args, fragment", [
    (("--margin", "-5"), "--margin: must be >= 0 %"),
    (("--running-time", "700"), "below the minimum running time"),
    (("--to", "150000"), "outside the line"),
    (("--journey", ORIGINAL, "--train", TTO / "trains" / "CH_Stadler_FLIRT_TPF.json"), "cannot arrive by 1450 s"),
    (("--journey", ORIGINAL), "names no train"),
])
def test_optimize_cli_refuses_impossible_requests(tmp_path, args, fragment):
    proc = run_cli("optimize", *args, "--out", tmp_path)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert fragment in proc.stderr and "Traceback" not in proc.stderr

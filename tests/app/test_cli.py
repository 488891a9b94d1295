"""The train-advisory console script, run as a user would (a real subprocess)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from train_advisory.io.resources import config_dir

EXE = Path(sys.executable).with_name("train-advisory")


def run_cli(*args, check=True):
    proc = subprocess.run([str(EXE), *map(str, args)], capture_output=True, text=True, timeout=120,
                          env={**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"})
    if check:
        assert proc.returncode == 0, proc.stderr
    return proc


def test_simulate_the_default_journey_as_json():
    out = json.loads(run_cli("simulate", "--json").stdout)
    assert out["line_id"] == "lgv_rhin_rhone_est" and out["status"] == "stopped"
    assert out["running_time_s"] == pytest.approx(1140, abs=0.5)
    assert out["max_overspeed_kmh"] == 0.0
    assert abs(out["final_position_error_m"]) < 1.0
    fastest = json.loads(run_cli("simulate", "--json", "--minimum-time").stdout)
    assert fastest["running_time_s"] < out["running_time_s"]
    assert fastest["net_energy_kwh"] > out["net_energy_kwh"]


def test_simulate_prints_the_three_figures():
    text = run_cli("simulate", "--from", "0", "--to", "Besancon Franche-Comte TGV", "--minimum-time").stdout
    for label in ("running time", "net energy", "max overspeed", "kWh"):
        assert label in text


def test_simulate_a_command_file_and_a_ttobench_pair(tmp_path):
    cmd = tmp_path / "cmd.yaml"
    cmd.write_text(yaml.safe_dump({"start_m": 51900, "segment_length_m": 200, "u": [1.0] * 20 + [0.0] * 100 +
                                   [-1.0]}))
    out = json.loads(run_cli("simulate", "--json", "--command", cmd).stdout)
    assert out["status"] == "stopped" and out["net_energy_kwh"] > 0
    tto = config_dir() / "ttobench"
    proc = run_cli("simulate", "--json", "--line", tto / "tracks" / "CH_StGallen_Wil.json", "--train",
                   tto / "trains" / "CH_Stadler_FLIRT_TPF.json")
    out = json.loads(proc.stdout)
    assert out["status"] == "stopped" and out["line_id"] == "CH_StGallen_Wil"
    for name in ("tracks/CH_StGallen_Wil.json", "trains/CH_Stadler_FLIRT_TPF.json"):   # said, not dropped
        assert f"{name}: ETCS braking data: ignored" in proc.stderr


def test_simulate_with_wind(tmp_path):
    wind = tmp_path / "wind.yaml"
    calm = json.loads(run_cli("simulate", "--json", "--minimum-time").stdout)
    wind.write_text(yaml.safe_dump({"position_m": [0, 137500], "along_track_mps": [-8.0, -8.0]}))
    head = json.loads(run_cli("simulate", "--json", "--minimum-time", "--wind", wind).stdout)
    assert head["net_energy_kwh"] > calm["net_energy_kwh"] * 1.02


@pytest.mark.parametrize("args, fragment", [
    (("--running-time", "600"), "below the minimum running time"),
    (("--to", "Nowhere"), "no station named 'Nowhere'"),
    (("--to", "200000"), "outside the line"),
    (("--line", "/nonexistent/line.yaml"), "/nonexistent/line.yaml: cannot read file"),
])
def test_bad_requests_exit_2_with_a_clear_message(args, fragment):
    proc = run_cli("simulate", *args, check=False)
    assert proc.returncode == 2
    assert fragment in proc.stderr
    assert "Traceback" not in proc.stderr


def test_generate_runs_writes_readable_bags_of_the_settings_runs(tmp_path):
    from train_advisory.app.synthetic_runs import DEFAULT_SETTINGS
    from train_advisory.io.measured_run import read_run

    settings = yaml.safe_load(DEFAULT_SETTINGS.read_text())
    settings["runs"] = [r for r in settings["runs"] if not settings["drivers"][r["driver"]].get("follows_plan")][:1]
    (tmp_path / "generator.yaml").write_text(yaml.safe_dump(settings))
    proc = run_cli("generate-runs", "--settings", tmp_path / "generator.yaml", "--out", tmp_path / "runs")
    run_id = settings["runs"][0]["run_id"]
    assert f"{run_id}: " in proc.stdout and "from the platform" in proc.stdout
    run = read_run(tmp_path / "runs" / run_id)
    assert run.run_id == run_id and run.train.train_id == settings["train_id"]

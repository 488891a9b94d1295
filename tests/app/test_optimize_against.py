"""``optimize --against BAG``: the measured run's journey planned on its recorded
running time, its meter against the plan (the paper's Fig. 7 comparison), on every bundled run."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import yaml

from train_advisory.app.cli import main as cli_main
from train_advisory.errors import InputError
from train_advisory.io import resources as bundled
from train_advisory.io.measured_run import read_run
from train_advisory.planning.measured import AT_STOP_M, measured_journey

RUNS = sorted(p for p in (bundled.bags_dir() / "runs").iterdir() if p.is_dir())


@pytest.fixture(scope="module")
def quick_settings(tmp_path_factory):
    """The bundled settings, cut short: this tests the comparison, not the optimiser."""
    data = yaml.safe_load((bundled.config_dir() / "optimizer.yaml").read_text())
    data["stages"] = [{"block_segments": 10, "sigma0": 0.05, "diagonal": False, "max_iterations": 15}]
    data["driveability"]["max_iterations"] = 15
    path = tmp_path_factory.mktemp("settings") / "optimizer.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_the_measured_journey_is_what_the_run_drove():
    run = read_run(RUNS[0])
    mj = measured_journey(run)
    assert mj.origin_m == run.departure_m and mj.destination_m == run.arrival_m
    assert abs(mj.trajectory.position_m[-1] - run.arrival_m) <= 25.0 and mj.trajectory.speed_mps[-1] <= 0.3
    assert 0.0 <= mj.departure_s < 60.0 and mj.running_time_s > 900.0
    meter = np.interp([mj.departure_s, mj.arrival_s], run.meter_t_s, run.net_j)
    assert mj.measured_energy_j == pytest.approx(meter[1] - meter[0])
    assert mj.trajectory.net_energy_j == pytest.approx(mj.measured_energy_j)


@pytest.mark.parametrize("bag", RUNS, ids=[p.name for p in RUNS])
def test_optimize_against_every_bundled_run(tmp_path, quick_settings, bag, capsys):
    out = tmp_path / "out"
    code = cli_main(["optimize", "--against", str(bag), "--settings", str(quick_settings), "--out", str(out)])
    doc = json.loads((out / "plan.json").read_text())
    assert code == (0 if doc["totals"]["feasible"] else 1), capsys.readouterr().err
    t = doc["totals"]
    mj = measured_journey(read_run(bag))
    assert t["measured_run"] == bag.name
    assert t["measured_energy_kwh"] == pytest.approx(mj.measured_energy_j / 3.6e6, abs=1e-3)
    assert t["measured_running_time_s"] == pytest.approx(mj.running_time_s, abs=1e-3)
    assert t["saving_vs_measured_pct"] == pytest.approx(100 * (1 - t["energy_kwh"] / t["measured_energy_kwh"]),
                                                        abs=0.01)
    assert abs(t["running_time_s"] - mj.running_time_s) <= 5.0          # planned on the same running time
    assert t["saving_vs_measured_pct"] > 0.0                             # the plan uses less than the driver
    assert (out / "fig7_speed_energy.png").stat().st_size > 10_000
    assert f"measured run {bag.name}" in capsys.readouterr().out


@pytest.mark.parametrize("extra, fragment", [
    (["--from", "51900"], "--from: --against takes the journey from the measured run"),
    (["--running-time", "1200"], "--running-time: --against takes the journey"),
    (["--restriction", "90000:93000:100"], "--restriction: --against plans the measured run's journey"),
])
def test_against_refuses_a_second_journey(tmp_path, extra, fragment, capsys):
    code = cli_main(["optimize", "--against", str(RUNS[0]), *extra, "--out", str(tmp_path / "o")])
    assert code == 2 and fragment in capsys.readouterr().err


def test_against_names_a_bag_that_is_not_there_or_never_stops(tmp_path, capsys):
    code = cli_main(["optimize", "--against", str(tmp_path / "nope"), "--out", str(tmp_path / "o")])
    assert code == 2 and "nope" in capsys.readouterr().err
    # a run whose RunInfo says it arrives elsewhere: the train never stops there
    run = read_run(RUNS[0])
    moved = dataclasses.replace(run, arrival_m=run.arrival_m - 10 * AT_STOP_M)
    with pytest.raises(InputError, match="never stops within 25 m of its arrival"):
        measured_journey(moved)

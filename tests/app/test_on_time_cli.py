"""``optimize --calibration`` and ``--on-time-probability`` on the bundled journey with the bundled
calibration report (in-process: ``train_advisory.app.cli.main``)."""

import json

import pytest

from train_advisory.app.cli import main
from train_advisory.io import resources


def test_the_chance_constrained_plan_on_the_bundled_journey(tmp_path, capsys):
    out = tmp_path / "plan"
    assert main(["optimize", "--calibration", "bundled", "--on-time-probability", "0.95", "--out", str(out)]) == 0
    totals = json.loads((out / "plan.json").read_text())["totals"]
    assert totals["on_time_draws"] == 500 and totals["on_time_target"] == 0.95
    assert totals["on_time_probability"] >= 0.95 and totals["feasible"] and totals["driveable"]
    assert 0.0 <= totals["time_reserve_s"] < 5.0
    assert totals["reserve_cost_kwh"] == pytest.approx(totals["energy_kwh"] - totals["deterministic_energy_kwh"],
                                                       abs=2e-3)
    assert totals["reserve_steps"][0]["time_reserve_s"] == 0.0
    q = totals["on_time_arrival_error_s"]
    assert q["p05"] <= q["p50"] <= q["p95"]
    text = capsys.readouterr().out
    assert "on time:" in text and "of 500 draws" in text
    # the nominal train file is not the calibrated one: said
    assert "not the calibrated one" in text and "c_n_per_mps2" in text


def write_report(path, std_c):
    path.write_text(json.dumps({"parameters": {
        "std_with_effects": {"c_n_per_mps2": std_c},
        "correlation_matrix": {"names": ["c_n_per_mps2"], "rho": [[1.0]]}}}))
    return path


@pytest.mark.parametrize("args, message", [
    (["--on-time-probability", "1.5", "--calibration", "bundled"], "--on-time-probability: must be within (0, 1)"),
    (["--on-time-probability", "0", "--calibration", "bundled"], "--on-time-probability: must be within (0, 1)"),
    (["--on-time-probability", "0.9"], "--on-time-probability: needs --calibration"),
    (["--calibration", "bundled", "--on-time-draws", "0"], "--on-time-draws: must be from 1"),
    (["--calibration", "bundled", "--reaction-delay", "-1"], "--reaction-delay: must be >= 0"),
    (["--calibration", "missing.json"], "missing.json: cannot read file"),
    (["--journey", str(resources.config_dir() / "journeys" / "stgallen_wil_two_legs.json"), "--calibration",
      "bundled"], "--calibration: not available for a TTOBench journey"),
])
def test_bad_on_time_options_are_one_line_and_exit_2(tmp_path, capsys, args, message):
    assert main(["optimize", *args, "--out", str(tmp_path / "o")]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "o" / "plan.json").exists()


def test_a_bad_report_and_an_unreachable_probability_exit_2(tmp_path, capsys):
    bad = write_report(tmp_path / "bad.json", -1.0)
    assert main(["optimize", "--calibration", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "bad.json: parameters.std_with_effects.c_n_per_mps2: must be >= 0" in capsys.readouterr().err
    # Davis C known to 10 %: the open-loop arrivals spread over minutes, no reserve under 5 s helps
    wide = write_report(tmp_path / "wide.json", 0.55)
    assert main(["optimize", "--calibration", str(wide), "--on-time-probability", "0.99", "--on-time-draws", "100",
                 "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "--on-time-probability: 0.99 cannot be met: no reserve under" in err
    assert not (tmp_path / "o" / "plan.json").exists()

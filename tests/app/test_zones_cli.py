"""The constraints of a real line end to end, through the command line as a user runs it: a plan
on the bundled line with two neutral sections, a regeneration-off zone and a power limit obeys
each on its simulated trajectory (the CSV), arrives on time and is driveable; a low-adhesion
stretch never sees a force over its limit; a passing window moves a plan that would pass too
early into it, without stopping, and says what that costs."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
import yaml
from test_cli import run_cli

from train_advisory.io import resources as bundled
from train_advisory.units import STANDARD_GRAVITY_MPS2

LINE = yaml.safe_load(bundled.line_path("lgv_rhin_rhone_est").read_text())
TRAIN = yaml.safe_load(bundled.train_path("tgv_dasye").read_text())
JOURNEY = yaml.safe_load(bundled.journey_path().read_text())
NEUTRAL = [[70000, 70400], [110000, 110400]]
REGEN_OFF = [125000, 131000]
POWER = [90000, 95000, 8000]     # kW


def _csv(path):
    rows = list(csv.DictReader(open(path)))
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}


def _inside(s, a, b, length_m):
    """Head positions at which some part of the train is on [a, b)."""
    return (s >= a) & (s < b + length_m)


def test_a_plan_obeys_the_zones_of_its_line(tmp_path):
    line = tmp_path / "line.yaml"
    line.write_text(yaml.safe_dump({**LINE, "neutral_sections": NEUTRAL, "regeneration_off": [REGEN_OFF],
                                    "power_limits": [POWER]}))
    run_cli("optimize", "--line", line, "--out", tmp_path / "out")
    plan = json.loads((tmp_path / "out" / "plan.json").read_text())
    totals = plan["totals"]
    assert totals["feasible"] and totals["driveable"] and abs(totals["arrival_time_error_s"]) <= 5.0
    notes = [p.get("note", "") for p in plan["phases"]]
    assert "coast through the neutral section at km 70.0" in notes
    assert "coast through the neutral section at km 110.0" in notes
    run_cli("simulate", "--line", line, "--command", tmp_path / "out" / "plan.json", "--csv", tmp_path / "run.csv")
    run = _csv(tmp_path / "run.csv")
    s, p = run["position_m"][:-1], run["power_w"][:-1]
    length = TRAIN["length_m"]
    for a, b in NEUTRAL:
        inside = _inside(s, a, b, length)
        assert inside.sum() > 5 and np.all(p[inside] == 0.0) and np.all(run["traction_n"][:-1][inside] == 0.0)
    inside = _inside(s, POWER[0], POWER[1], length)
    assert inside.sum() > 5 and p[inside].max() <= POWER[2] * 1e3 * (1 + 1e-9)
    inside = _inside(s, *REGEN_OFF, length)
    assert inside.sum() > 5 and p[inside].min() >= 0.0 and run["electric_brake_n"][:-1][inside].max() > 0.0
    assert run["speed_mps"].max() <= run["speed_limit_mps"].max()
    assert abs(run["t_s"][-1] - run["t_s"][0] - 1140.0) <= 5.0


def test_low_adhesion_caps_every_force(tmp_path):
    stretch = {"start_m": 125000, "end_m": 131000, "adhesion": 0.05}    # the braking into Belfort
    journey = tmp_path / "journey.yaml"
    journey.write_text(yaml.safe_dump({**JOURNEY, "low_adhesion": [stretch]}))
    dry = json.loads(run_cli("simulate", "--json", "--minimum-time").stdout)
    run_cli("simulate", "--journey", journey, "--minimum-time", "--csv", tmp_path / "wet.csv")
    wet = json.loads(run_cli("simulate", "--journey", journey, "--minimum-time", "--json").stdout)
    assert wet["running_time_s"] > dry["running_time_s"]          # it brakes earlier
    run = _csv(tmp_path / "wet.csv")
    inside = _inside(run["position_m"][:-1], stretch["start_m"], stretch["end_m"], TRAIN["length_m"])
    cap = 0.05 * TRAIN["mass_kg"] * STANDARD_GRAVITY_MPS2
    brake = (run["electric_brake_n"] + run["pneumatic_brake_n"])[:-1][inside]
    assert inside.sum() > 5 and brake.max() <= cap * (1 + 1e-9) and brake.max() > 0.9 * cap
    assert run["traction_n"][:-1][inside].max() <= cap * (1 + 1e-9)
    assert wet["max_overspeed_kmh"] == 0.0 and abs(wet["final_position_error_m"]) < 10.0


def test_a_passing_window_moves_the_plan_into_it(tmp_path):
    free = tmp_path / "free"
    run_cli("optimize", "--out", free)
    seg = json.loads((free / "plan.json").read_text())["segments"]
    x = np.array([g["start_m"] for g in seg])
    t_free = float(np.interp(95000.0, x, [g["passing_time_s"] for g in seg]))
    window = {"position_m": 95000, "earliest_s": round(t_free) + 25, "latest_s": round(t_free) + 45}
    journey = tmp_path / "journey.yaml"
    journey.write_text(yaml.safe_dump({**JOURNEY, "passing_windows": [window]}))
    run_cli("optimize", "--journey", journey, "--out", tmp_path / "out")
    totals = json.loads((tmp_path / "out" / "plan.json").read_text())["totals"]
    (passed,) = totals["passing_windows"]
    assert window["earliest_s"] <= passed["passing_time_s"] <= window["latest_s"]
    assert passed["passing_speed_mps"] > 10.0                     # passed, not stopped at
    assert totals["feasible"] and totals["passing_windows_cost_kwh"] > 0.0
    assert totals["without_windows_energy_kwh"] == pytest.approx(totals["energy_kwh"]
                                                                 - totals["passing_windows_cost_kwh"], abs=2e-3)


def test_a_window_that_cannot_be_met_is_refused(tmp_path):
    journey = tmp_path / "journey.yaml"
    journey.write_text(yaml.safe_dump({**JOURNEY, "passing_windows": [{"position_m": 95000, "latest_s": 100}]}))
    proc = run_cli("optimize", "--journey", journey, "--out", tmp_path / "out", check=False)
    assert proc.returncode == 2
    assert "passing_windows[0]" in proc.stderr and "cannot be met" in proc.stderr

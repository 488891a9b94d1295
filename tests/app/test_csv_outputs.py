"""The CSV outputs: plan.csv beside plan.json, ``simulate --csv FILE``, and the
calibration's residuals.csv beside report.json; each read back with the csv module and checked
against the JSON the same command writes."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest
import yaml

from train_advisory.app.cli import main
from train_advisory.app.cli.simulate import TRAJECTORY_CSV_COLUMNS
from train_advisory.calibration.report import RESIDUALS_CSV_COLUMNS
from train_advisory.io import resources
from train_advisory.io.csv_files import write_csv
from train_advisory.planning.drive_rule import phase_of
from train_advisory.planning.plan import PLAN_CSV_COLUMNS

TTO = resources.config_dir() / "ttobench"
TWO_LEGS = resources.config_dir() / "journeys" / "stgallen_wil_two_legs.json"
FLIRT = TTO / "trains" / "CH_Stadler_FLIRT_TPF.json"
# a short search (one phase, a few iterations): the CSV is what is tested, not the optimiser
FAST_SETTINGS = {"popsize": 6, "seed": 1,
                 "stages": [{"block_segments": 20, "sigma0": 0.05, "diagonal": False, "max_iterations": 3}]}


def read_csv(path):
    with open(path, newline="", encoding="utf-8") as fh:
        rows = list(csv.reader(fh))
    return rows[0], rows[1:]


def as_dicts(path):
    with open(path, newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


# -- the writer --------------------------------------------------------------------------------------
def test_write_csv_reads_back_exactly(tmp_path):
    values = [0.1, 1 / 3, 2.0 ** -1074, 1e300, -0.0, math.pi * 1e7, np.float64(2) / 3, np.float32(0.1)]
    path = tmp_path / "x.csv"
    write_csv(path, ("i", "x", "name", "flag", "missing"),
              [(np.int64(i), v, f"run {i}, with a comma", bool(i % 2), None) for i, v in enumerate(values)])
    header, rows = read_csv(path)
    assert header == ["i", "x", "name", "flag", "missing"]
    assert len(rows) == len(values)
    for i, (row, v) in enumerate(zip(rows, values)):
        assert row[0] == str(i) and float(row[1]) == float(v) and row[2] == f"run {i}, with a comma"
        assert row[3] == ("true" if i % 2 else "false") and row[4] == ""
    assert math.copysign(1.0, float(rows[4][1])) == -1.0          # -0.0 keeps its sign
    assert path.read_bytes().count(b"\r") == 0                     # plain \n line ends
    write_csv(path, ("x",), [(float("nan"),), (float("inf"),), (-np.inf,)])
    got = [float(r[0]) for r in read_csv(path)[1]]
    assert math.isnan(got[0]) and got[1:] == [math.inf, -math.inf]


def test_a_row_of_the_wrong_length_leaves_the_previous_file(tmp_path):
    path = tmp_path / "x.csv"
    path.write_text("previous\n")
    with pytest.raises(ValueError, match="row 1 has 1 fields for 2 columns"):
        write_csv(path, ("a", "b"), [(1, 2), (3,)])
    assert path.read_text() == "previous\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.csv"]   # no temporary file left
    with pytest.raises(TypeError):
        write_csv(path, ("a",), [(object(),)])


# -- the phase of a segment ---------------------------------------------------------------------------
@pytest.mark.parametrize("u, phase", [
    (1.0, "power"), (0.95, "power"), (0.9499, "hold"), (0.5, "hold"), (0.0201, "hold"), (0.02, "coast"),
    (0.0, "coast"), (-0.02, "coast"), (-0.0201, "brake"), (-1.0, "brake"), (np.float64(0.3), "hold"),
])
def test_phase_of_a_command(u, phase):
    assert phase_of(u) == phase


def test_the_onboard_advice_uses_the_same_bands():
    from train_advisory.onboard.advice import action_for

    for u in np.linspace(-1, 1, 401):
        expected = {"power": "accelerate"}.get(phase_of(u), phase_of(u))
        assert action_for(float(u), 50.0, 50.0) == expected, u


# -- plan.csv -----------------------------------------------------------------------------------------
def optimize(tmp_path, *args):
    settings = tmp_path / "fast.yaml"
    settings.write_text(yaml.safe_dump(FAST_SETTINGS))
    out = tmp_path / "out"
    code = main(["optimize", *map(str, args), "--settings", str(settings), "--out", str(out)])
    doc = json.loads((out / "plan.json").read_text())
    assert code == (0 if doc["totals"]["feasible"] else 1)   # 1: a plan that misses a tolerance is still written
    return doc, out / "plan.csv"


def check_plan_csv(doc, path):
    header, _ = read_csv(path)
    assert tuple(header) == PLAN_CSV_COLUMNS
    rows = as_dicts(path)
    segments = doc["segments"]
    assert len(rows) == len(segments)
    pairs = (("start_m", "start_m", 1e-3), ("end_m", "end_m", 1e-3), ("u", "u", 1e-5),
             ("entry_speed_mps", "speed_mps", 1e-4), ("exit_speed_mps", "exit_speed_mps", 1e-4),
             ("entry_time_s", "passing_time_s", 1e-3), ("exit_time_s", "exit_time_s", 1e-3))
    for row, seg in zip(rows, segments):
        for col, key, rounding in pairs:   # plan.json rounds; plan.csv has every digit
            assert float(row[col]) == pytest.approx(seg[key], abs=rounding), (col, row, seg)
        assert row["phase"] == phase_of(float(row["u"]))
        assert int(row["leg"]) == seg.get("leg", 0)
    energy_kwh = sum(float(r["net_energy_j"]) for r in rows) / 3.6e6
    assert energy_kwh == pytest.approx(doc["totals"]["energy_kwh"], abs=2e-3)
    return rows


def test_optimize_writes_plan_csv_beside_plan_json(tmp_path):
    doc, path = optimize(tmp_path, "--from", "0", "--to", "Besancon Franche-Comte TGV", "--margin", "8")
    rows = check_plan_csv(doc, path)
    assert {r["leg"] for r in rows} == {"0"}
    assert float(rows[0]["u"]) >= 0.95 and rows[0]["phase"] == "power"   # it starts from standstill
    assert float(rows[-1]["exit_time_s"]) - float(rows[0]["entry_time_s"]) == pytest.approx(
        doc["totals"]["running_time_s"], abs=0.05)


def test_plan_csv_of_a_journey_with_stops_has_a_leg_column(tmp_path):
    doc, path = optimize(tmp_path, "--journey", TWO_LEGS, "--train", FLIRT)
    rows = check_plan_csv(doc, path)
    assert [int(r["leg"]) for r in rows] == [s["leg"] for s in doc["segments"]]
    assert {r["leg"] for r in rows} == {"0", "1"}
    for i, leg in enumerate(doc["legs"]):
        mine = [r for r in rows if r["leg"] == str(i)]
        assert sum(float(r["net_energy_j"]) for r in mine) / 3.6e6 == pytest.approx(leg["totals"]["energy_kwh"],
                                                                                     abs=2e-3)
        assert float(mine[0]["entry_time_s"]) == pytest.approx(leg["totals"]["departure_s"])
    assert {r["phase"] for r in rows} >= {"hold", "coast", "brake"}


# -- simulate --csv -------------------------------------------------------------------------------------
def test_simulate_writes_the_trajectory_as_csv(tmp_path, capsys):
    cmd = tmp_path / "cmd.yaml"
    cmd.write_text(yaml.safe_dump({"start_m": 51900, "segment_length_m": 200, "u": [1.0] * 20 + [0.0] * 100 +
                                   [-1.0]}))
    path = tmp_path / "traj.csv"
    assert main(["simulate", "--json", "--command", str(cmd), "--csv", str(path)]) == 0
    summary = json.loads(capsys.readouterr().out)   # --json: stdout stays one JSON object
    header, rows = read_csv(path)
    assert tuple(header) == TRAJECTORY_CSV_COLUMNS
    x = np.array(rows, dtype=float)
    col = {name: x[:, k] for k, name in enumerate(header)}
    assert len(rows) > 100
    assert col["t_s"][-1] - col["t_s"][0] == pytest.approx(summary["running_time_s"], abs=5e-4)
    assert col["consumed_j"][-1] / 3.6e6 == pytest.approx(summary["consumed_kwh"], abs=5e-4)
    assert col["regenerated_j"][-1] / 3.6e6 == pytest.approx(summary["regenerated_kwh"], abs=5e-4)
    assert col["speed_mps"][-1] == pytest.approx(summary["final_speed_mps"], abs=5e-5)
    assert np.all(np.diff(col["t_s"]) > 0) and np.all(np.diff(col["consumed_j"]) >= 0)
    assert set(np.unique(col["u"])) <= {1.0, 0.0, -1.0} and {1.0, 0.0} <= set(np.unique(col["u"]))
    assert np.all(col["speed_limit_mps"] > 0)
    over = np.max(col["speed_mps"] - col["speed_limit_mps"])
    assert max(over, 0.0) * 3.6 == pytest.approx(summary["max_overspeed_kmh"], abs=1e-3)


def test_simulate_csv_has_one_row_per_recorded_step(tmp_path):
    from train_advisory.app.cli.simulate import write_trajectory_csv
    from train_advisory.planning.minimum_time import minimum_time_run
    from train_advisory.sim.simulator import Simulator

    _, line, train = resources.journey_setup()
    sim = Simulator(line, train)
    traj = minimum_time_run(sim, 51_900.0, 60_000.0).trajectory
    path = tmp_path / "t.csv"
    write_trajectory_csv(str(path), traj, sim)
    _, rows = read_csv(path)
    assert len(rows) == len(traj.t_s)
    limit_col = TRAJECTORY_CSV_COLUMNS.index("speed_limit_mps")
    for k, name in enumerate(TRAJECTORY_CSV_COLUMNS[:limit_col]):   # every digit of the arrays
        assert [float(r[k]) for r in rows] == getattr(traj, name).tolist(), name
    forces = sim.forces(traj)
    for name in ("traction_n", "electric_brake_n", "pneumatic_brake_n"):
        k = TRAJECTORY_CSV_COLUMNS.index(name)
        assert [float(r[k]) for r in rows] == getattr(forces, name).tolist(), name
    k = TRAJECTORY_CSV_COLUMNS.index("traction_n")
    assert max(float(r[k]) for r in rows) > 1e5          # the minimum-time run: full traction


@pytest.mark.parametrize("where, fragment", [
    ("missing/t.csv", "does not exist"),
    ("", "it is a folder"),
    ("a_file/t.csv", "is not a folder"),
])
def test_a_bad_csv_path_is_a_clear_error(tmp_path, capsys, where, fragment):
    (tmp_path / "a_file").write_text("x")
    path = tmp_path / where if where else tmp_path
    assert main(["simulate", "--minimum-time", "--csv", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("train-advisory: error: --csv: cannot write") and str(path) in err and fragment in err
    assert "Traceback" not in err


# -- residuals.csv ----------------------------------------------------------------------------------
def test_calibrate_writes_the_residuals_per_run(tmp_path):
    out = tmp_path / "cal"
    assert main(["calibrate", "--no-plots", "--out", str(out)]) == 0
    report = json.loads((out / "report.json").read_text())
    header, _ = read_csv(out / "residuals.csv")
    assert tuple(header) == RESIDUALS_CSV_COLUMNS
    rows = as_dicts(out / "residuals.csv")
    runs = report["runs"]
    assert [(r["run_id"], r["set"]) for r in rows] == (
        [(i, "identification") for i in runs["identification"]] + [(v, "validation") for v in runs["validation"]]
        + [(x, "extrapolation") for x in runs["extrapolation"]])
    assert runs["extrapolation"]
    for model in ("nominal", "calibrated", "with_effects"):
        per_run = report["per_run_error_pct"][model]
        for r in rows:   # the report's numbers, every digit
            assert float(r[f"{model}_error_pct"]) == per_run[r["run_id"]]
        for split in ("identification", "validation", "extrapolation"):
            mean = np.mean([float(r[f"{model}_error_pct"]) for r in rows if r["set"] == split])
            assert mean == pytest.approx(report["error_pct"][model][split], rel=1e-12)
    for r in rows:
        measured = float(r["measured_energy_kwh"])
        assert measured > 100
        gap = {m: abs(float(r[f"{m}_energy_kwh"]) / measured - 1) for m in ("nominal", "with_effects")}
        assert gap["with_effects"] < 0.01 < gap["nominal"]   # the bundled runs: ~7 % off before, < 1 % after

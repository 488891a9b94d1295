"""Measured runs towards decreasing chainage: the generator
writes them in chainage, the reader puts them on the line as travelled, and calibration uses
runs of both directions together."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from train_advisory.calibration.report import calibrate_runs
from train_advisory.io.config_files import load_train
from train_advisory.io.measured_run import _read_messages, read_run, read_runs
from train_advisory.model.line import Direction

PROJECT_ROOT = Path(__file__).resolve().parents[2]

BES, BEL = "Besancon Franche-Comte TGV", "Belfort-Montbeliard TGV"
RUNS = [  # identification: two each way; validation: one each way
    {"run_id": "f1_sporty", "from": BES, "to": BEL, "driver": "sporty", "mass_kg": 424000, "wind_mps": -2.0},
    {"run_id": "b1_steady", "from": BEL, "to": BES, "driver": "steady", "mass_kg": 428000, "wind_mps": 2.0},
    {"run_id": "f2_coaster", "from": BES, "to": BEL, "driver": "coaster", "mass_kg": 420000, "wind_mps": 1.0},
    {"run_id": "b2_sporty", "from": BEL, "to": BES, "driver": "sporty", "mass_kg": 426000, "wind_mps": -1.0},
    {"run_id": "v1_relaxed", "from": BES, "to": BEL, "driver": "relaxed", "mass_kg": 425000, "wind_mps": 0.0},
    {"run_id": "v2_relaxed", "from": BEL, "to": BES, "driver": "relaxed", "mass_kg": 423000, "wind_mps": 0.0},
]


@pytest.fixture(scope="module")
def runs(run_generator, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("both_ways")
    made = run_generator.generate(tmp, runs=RUNS, effects={}).made
    assert all(abs(m.stop_error_m) < 5.0 for m in made), [(m.run_id, m.stop_error_m) for m in made]
    return tmp, {m.run_id: m for m in made}


def test_a_return_run_is_written_in_chainage_and_read_on_the_line_as_travelled(runs):
    tmp, _ = runs
    bag = tmp / "b1_steady"
    msgs, _ = _read_messages(bag)             # the bag itself: chainage, decreasing along the run
    positions = [m.position_m for m in msgs["/train/state"]]
    assert positions[0] == pytest.approx(131_000.0, abs=2.0) and positions[-1] == pytest.approx(51_900.0, abs=5.0)
    run = read_run(bag)
    assert run.line.direction is Direction.DECREASING
    assert run.departure_m < run.arrival_m and np.all(np.diff(run.position_m) > -1.0)   # run positions increase
    assert run.line.chainage.chainage_m(run.departure_m) == pytest.approx(131_000.0)
    np.testing.assert_allclose(run.line.chainage.chainage_m(run.position_m), positions)
    assert read_run(tmp / "f1_sporty").line.direction is Direction.INCREASING


def test_calibration_uses_runs_of_both_directions(runs):
    tmp, _ = runs
    got = read_runs(sorted(tmp.glob("*")))
    assert not got.errors
    by_id = {r.run_id: r for r in got.runs}
    ident = [by_id[r["run_id"]] for r in RUNS[:4]]
    valid = [by_id[r["run_id"]] for r in RUNS[4:]]
    nominal = load_train(PROJECT_ROOT / "config" / "trains" / "tgv_dasye.yaml")
    report = calibrate_runs(ident, valid, nominal)
    errors = report.per_run_error_pct()
    assert set(errors["nominal"]) == {r["run_id"] for r in RUNS}
    # the truth differs from the nominal train by several percent; calibrated on runs of both
    # directions, the model predicts a validation run of each direction far better
    for run_id in ("v1_relaxed", "v2_relaxed"):
        nominal_err, calibrated_err = abs(errors["nominal"][run_id]), abs(errors["calibrated"][run_id])
        assert calibrated_err < 0.5 * nominal_err and calibrated_err < 1.0, (run_id, nominal_err, calibrated_err)

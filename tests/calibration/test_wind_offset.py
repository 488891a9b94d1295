"""A constant wind the forecast lacks: named from runs in both directions, where its
sign relative to the train changes; not claimed from runs that all go one way, where it is a change
of Davis A and B — and then a return run in the extrapolation set shows the model does not
extrapolate."""

from __future__ import annotations

from pathlib import Path

import pytest

from train_advisory.calibration.report import calibrate_runs
from train_advisory.io.config_files import load_train

PROJECT_ROOT = Path(__file__).resolve().parents[2]

BES, BEL = "Besancon Franche-Comte TGV", "Belfort-Montbeliard TGV"
WIND_MPS = 3.0     # the undeclared wind, along increasing chainage: a tailwind Besancon -> Belfort
RUNS = [
    {"run_id": "f1_sporty", "from": BES, "to": BEL, "driver": "sporty", "mass_kg": 424000, "wind_mps": -2.0},
    {"run_id": "f2_coaster", "from": BES, "to": BEL, "driver": "coaster", "mass_kg": 420000, "wind_mps": 1.0},
    {"run_id": "f3_steady", "from": BES, "to": BEL, "driver": "steady", "mass_kg": 427000, "wind_mps": 0.5,
     "wind_swing_mps": 1.0},
    {"run_id": "b1_steady", "from": BEL, "to": BES, "driver": "steady", "mass_kg": 428000, "wind_mps": 2.0},
    {"run_id": "b2_sporty", "from": BEL, "to": BES, "driver": "sporty", "mass_kg": 426000, "wind_mps": -1.0},
    {"run_id": "b3_relaxed", "from": BEL, "to": BES, "driver": "relaxed", "mass_kg": 423000, "wind_mps": 0.0},
]


@pytest.fixture(scope="module")
def runs(run_generator, tmp_path_factory):
    got = run_generator.generate(tmp_path_factory.mktemp("wind"), runs=RUNS, effects={"wind_offset_mps": WIND_MPS})
    return {r.run_id: r for r in got.runs}


@pytest.fixture(scope="module")
def nominal():
    return load_train(PROJECT_ROOT / "config" / "trains" / "tgv_dasye.yaml")


def test_a_constant_wind_is_named_from_runs_in_both_directions(runs, nominal):
    ident = [runs[i] for i in ("f1_sporty", "b1_steady", "f2_coaster", "b2_sporty")]
    valid = [runs[i] for i in ("f3_steady", "b3_relaxed")]
    report = calibrate_runs(ident, valid, nominal)
    assert [e.id for e in report.search.selected] == ["wind_offset"]
    found = report.search.selected[0].parameters["wind_offset_mps"]
    assert found == pytest.approx(WIND_MPS, abs=0.3)    # + along the chainage, as the truth's (measured: 2.96)
    assert report.search.selected[0].determined
    err = report.error_pct()
    assert err["with_effects"]["validation"] < 0.5 * err["calibrated"]["validation"]
    assert err["with_effects"]["validation"] < 0.3


def test_one_way_runs_do_not_claim_the_wind_and_a_return_run_shows_the_model_does_not_extrapolate(runs, nominal):
    ident = [runs[i] for i in ("f1_sporty", "f2_coaster", "f3_steady")]
    report = calibrate_runs(ident, [], nominal, extrapolation=[runs["b1_steady"], runs["b2_sporty"]])
    assert "wind_offset" not in [e.id for e in report.search.selected]
    wind = next(c for c in report.search.rounds[0] if c.id == "wind_offset")
    assert not wind.identifiable and "confounded" in wind.reason and "Davis A and B" in wind.reason
    # the runs the fit saw are predicted well (the base parameters absorbed the wind) ...
    err = report.error_pct()
    assert err["calibrated"]["identification"] < 0.3
    # ... the runs back are not, and the report says so
    assert err["with_effects"]["extrapolation"] > 1.0
    assert report.search.unexplained
    assert any("extrapolat" in n for n in report.search.notes)
    d = report.to_dict()
    assert d["runs"]["extrapolation"] == ["b1_steady", "b2_sporty"]
    assert d["effects"]["extrapolation_error_pct"]["with_effects"] == pytest.approx(
        err["with_effects"]["extrapolation"])

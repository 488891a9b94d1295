"""Kinematic evidence and the noise floor from the data.

Runs of one driving style (the generator's ``steady`` driver, three journeys): on such runs the 8
base parameters absorb a heavier train (the energy's held-out error drops too little to name
it) and a regeneration cap a little below the electric brake's power; the phases where the
forces are known (braking, full traction) name them."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from train_advisory.calibration import identification as cal
from train_advisory.calibration.effect_search import SearchSettings, search
from train_advisory.calibration.effects import library
from train_advisory.calibration.evidence import kinematic_evidence
from train_advisory.calibration.noise_floor import estimate_noise_floor, meter_quantum_j
from train_advisory.calibration.outputs import write_outputs
from train_advisory.calibration.report import calibrate_runs
from train_advisory.io.config_files import load_train

PROJECT_ROOT = Path(__file__).resolve().parents[2]

NOMINAL = load_train(PROJECT_ROOT / "config" / "trains" / "tgv_dasye.yaml")
BES, BEL, VIL = "Besancon Franche-Comte TGV", "Belfort-Montbeliard TGV", "Villers-les-Pots"
JOURNEYS = [(BES, BEL, 424000, -2.0), (VIL, BES, 430000, 1.0), (VIL, BEL, 418000, 2.0), (BES, BEL, 427000, 0.5),
            (VIL, BES, 421000, -1.0), (BES, BEL, 433000, 3.0)]   # 4 identification, 2 validation
MASS_OFFSET_KG = 25_440.0      # +6 % of the declared 424 t
REGEN_CAP_W = 4.5e6            # the electric brake feeds the catenary up to about 4.9 MW


def runs_of(run_generator, tmp: Path, driver: str, effects: dict, recorder: dict | None = None, seed: int = 7):
    """The six JOURNEYS driven by ``driver`` with ``effects`` in the truth: (4 identification, 2 validation runs)."""
    runs = [{"run_id": f"s{i + 1}", "from": a, "to": b, "driver": driver, "mass_kg": m, "wind_mps": w,
             "wind_swing_mps": 1.0} for i, (a, b, m, w) in enumerate(JOURNEYS)]
    got = run_generator.generate(tmp, runs=runs, effects=effects, recorder=recorder, seed=seed).runs
    return got[:4], got[4:]


@pytest.fixture(scope="module")
def heavier(run_generator, tmp_path_factory):
    return runs_of(run_generator, tmp_path_factory.mktemp("heavier"), "steady", {"mass_offset_kg": MASS_OFFSET_KG})


@pytest.fixture(scope="module")
def capped(run_generator, tmp_path_factory):
    return runs_of(run_generator, tmp_path_factory.mktemp("capped"), "steady", {"regen_max_power_w": REGEN_CAP_W})


@pytest.fixture(scope="module")
def clean(run_generator, tmp_path_factory):
    return runs_of(run_generator, tmp_path_factory.mktemp("clean"), "steady", {})


def energy_only(ident):
    models = cal.prepare(ident)
    calibrated = cal.identify(models, NOMINAL)
    return search(models, NOMINAL, calibrated, library(NOMINAL), settings=SearchSettings(kinematics=False))


def test_a_heavier_train_is_named_by_the_kinematics_although_the_energy_absorbs_it(heavier, tmp_path):
    ident, valid = heavier
    # the energy alone: the base parameters absorb the 6 % (no effect named)
    alone = energy_only(ident)
    assert "mass_offset" not in [e.id for e in alone.selected]
    report = calibrate_runs(ident, valid, NOMINAL)
    chosen = {e.id: e for e in report.search.selected}
    assert "mass_offset" in chosen
    assert chosen["mass_offset"].parameters["mass_offset_kg"] == pytest.approx(MASS_OFFSET_KG, rel=0.5)
    kin = report.search.kinematics[0].evidence["mass_offset"]
    assert kin.named and kin.value == pytest.approx(MASS_OFFSET_KG, rel=0.35)
    assert {"regen_limit", "adhesion_limit"}.isdisjoint(chosen)
    # report.json and report.md say which phases of which runs carried it, and the statistic
    write_outputs(report, tmp_path, plots=True)
    d = json.loads((tmp_path / "report.json").read_text())
    ev = next(c for c in d["effects"]["candidates"] if c["id"] == "mass_offset")["evidence"]["kinematics"]
    assert ev["named"] and ev["statistic_value"] >= 4.0
    phases = ev["phases"]
    assert {p["run"] for p in phases} <= {m.run_id for m in report.identification} and len(phases) >= 4
    assert any("electric brake alone" in p["phase"] for p in phases)
    md = (tmp_path / "report.md").read_text()
    assert "Kinematic evidence" in md and "electric brake alone" in md


def test_a_regeneration_cap_is_named_by_the_plateau_of_regenerated_power(capped):
    ident, valid = capped
    alone = energy_only(ident)
    assert "regen_limit" not in [e.id for e in alone.selected]       # the energy alone misses it
    report = calibrate_runs(ident, valid, NOMINAL)
    chosen = {e.id: e for e in report.search.selected}
    assert "regen_limit" in chosen
    assert chosen["regen_limit"].parameters["regen_max_power_w"] == pytest.approx(REGEN_CAP_W, rel=0.05)
    kin = report.search.kinematics[0].evidence["regen_limit"]
    assert kin.named and kin.value == pytest.approx(REGEN_CAP_W, rel=0.02)
    assert kin.phases and all("braking" in p.phase for p in kin.phases)
    assert "mass_offset" not in chosen
    assert not report.search.unexplained


def test_clean_runs_name_neither_from_the_kinematics(run_generator, clean):
    ident, valid = clean
    report = calibrate_runs(ident, valid, NOMINAL)
    assert report.search.selected == []
    kin = report.search.kinematics[0].evidence
    assert not kin["mass_offset"].named and abs(kin["mass_offset"].value) < 0.03 * NOMINAL.mass_kg
    assert not kin["regen_limit"].named and not kin["adhesion_limit"].named
    assert kin["resistance_from_coasting"].value == pytest.approx(1.0, abs=0.05)
    assert not report.search.unexplained
    d = report.to_dict()["effects"]["noise_floor"]
    assert set(d["components_pct"]) == {"meter_resolution", "repeatability", "reproduction"}
    assert d["threshold_pct"] == pytest.approx(d["factor"] * d["floor_pct"])
    c = d["components_pct"]
    assert d["repeatability_counted_pct"] == pytest.approx(min(c["repeatability"], 2 * c["reproduction"]))
    assert d["floor_pct"] == pytest.approx(max(c["meter_resolution"], c["reproduction"],
                                               d["repeatability_counted_pct"]))
    assert d["meter_quantum_j"] == pytest.approx(run_generator.base["recorder"]["meter_quantum_j"])
    assert report.search.explained_error_pct == pytest.approx(d["threshold_pct"])


def test_an_adhesion_limit_is_named_from_the_acceleration_ceilings(run_generator, tmp_path):
    ident, _ = runs_of(run_generator, tmp_path, "sporty", {"adhesion_max_force_n": 180_000.0})
    models = cal.prepare(ident)
    fit = cal.identify(models, NOMINAL)
    ev = kinematic_evidence(models, fit.train).evidence
    assert ev["adhesion_limit"].named
    assert ev["adhesion_limit"].value == pytest.approx(180_000.0, rel=0.05)
    assert any("force-limited" in p.phase for p in ev["adhesion_limit"].phases)
    # a driver who never pulls at full power carries no evidence of it
    relaxed, _ = runs_of(run_generator, tmp_path / "relaxed", "relaxed", {"adhesion_max_force_n": 180_000.0})
    models = cal.prepare(relaxed)
    ev = kinematic_evidence(models, cal.identify(models, NOMINAL).train).evidence["adhesion_limit"]
    assert not ev.named and not math.isfinite(ev.value)


def test_the_noise_floor_rises_with_the_recorders_noise_and_quantisation(run_generator, clean, tmp_path):
    coarse = {"position_noise_m": 1.5, "speed_noise_mps": 0.15, "meter_quantum_j": 36e6}   # a 10 kWh meter
    noisy, _ = runs_of(run_generator, tmp_path, "steady", {}, recorder=coarse, seed=11)
    floors = []
    for ident in (clean[0], noisy):
        models = cal.prepare(ident)
        floors.append(estimate_noise_floor(models, cal.identify(models, NOMINAL), NOMINAL))
    quiet, loud = floors
    assert meter_quantum_j(noisy[0]) == pytest.approx(36e6)
    assert loud.meter_quantum_j == pytest.approx(36e6) and quiet.meter_quantum_j == pytest.approx(3.6e5)
    assert loud.position_noise_m > 2 * quiet.position_noise_m and loud.speed_noise_mps > 2 * quiet.speed_noise_mps
    assert loud.meter_resolution_pct > 10 * quiet.meter_resolution_pct
    assert loud.floor_pct > 1.5 * quiet.floor_pct and loud.threshold_pct > quiet.threshold_pct


def test_the_new_calibration_settings_are_checked(tmp_path):
    from train_advisory.calibration.report import load_settings
    from train_advisory.errors import InputError

    p = tmp_path / "c.yaml"
    p.write_text("effects: {noise_floor_factor: 0}\n")
    with pytest.raises(InputError, match=r"effects\.noise_floor_factor"):
        load_settings(p)
    p.write_text("effects: {kinematics: maybe}\n")
    with pytest.raises(InputError, match=r"effects\.kinematics"):
        load_settings(p)
    p.write_text("effects: {noise_floor_factor: 2.5, kinematics: false}\n")
    _, search_settings = load_settings(p)
    assert search_settings.noise_floor_factor == 2.5 and search_settings.kinematics is False
    assert search_settings.explained_error_pct is None          # from the data unless fixed
    p.write_text("effects: {explained_error_pct: 0.4}\n")
    assert load_settings(p)[1].explained_error_pct == 0.4
    # the bundled settings file: the threshold from the data, kinematics on
    _, bundled = load_settings(PROJECT_ROOT / "config" / "calibration.yaml")
    assert bundled.explained_error_pct is None and bundled.kinematics and bundled.noise_floor_factor == 3.0

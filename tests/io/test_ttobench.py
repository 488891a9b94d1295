"""Every bundled TTOBench sample imports into the core models, in SI, and runs."""


import json

import numpy as np
import pytest

from train_advisory.errors import InputError
from train_advisory.io.resources import config_dir
from train_advisory.io.ttobench import load_ttobench_track, load_ttobench_train
from train_advisory.planning.minimum_time import minimum_time_run
from train_advisory.sim.simulator import Simulator

TTOBENCH = config_dir() / "ttobench"
TRACKS = sorted((TTOBENCH / "tracks").glob("*.json"))
TRAINS = sorted((TTOBENCH / "trains").glob("*.json"))


@pytest.mark.parametrize("path", TRACKS, ids=lambda p: p.stem)
def test_track_imports(path):
    raw = json.loads(path.read_text())
    line = load_ttobench_track(path)
    assert line.length_m == raw["stops"]["values"][-1]
    first_limit = raw["speed limits"]["values"][0][1]
    assert line.speed_limits(0.0) == pytest.approx(first_limit / 3.6)
    g_pos, g_permil = raw["gradients"]["values"][-1]
    assert line.gradients(g_pos + 0.1) == pytest.approx(g_permil / 1000)
    assert len(line.stations) == len(raw["stops"]["values"])
    if "tunnels" in raw:
        start, length, section = raw["tunnels"]["values"][0]
        assert (line.tunnels[0].start_m, line.tunnels[0].end_m, line.tunnels[0].cross_section_m2) == (
            start, start + length, section)


def test_clothoid_curvature_is_linear_between_the_radii():
    line = load_ttobench_track(TTOBENCH / "tracks" / "CH_StGallen_Wil.json")
    # row [49.6, 502.0, 3570.0] up to 125.6: a transition from R 502 m to R 3570 m
    k = line.curvature_per_m(np.array([49.6, 87.6, 125.5]))
    assert k[0] == pytest.approx(1 / 502.0)
    assert k[1] == pytest.approx(0.5 * (1 / 502.0 + 1 / 3570.0), rel=1e-3)
    # "infinity" is straight, negative radii curve the other way but resist the same
    assert line.curvature_per_m(np.array([300.0]))[0] == 0.0
    assert line.curvature_per_m(np.array([350.0]))[0] == pytest.approx(1 / 5700.0)


@pytest.mark.parametrize("path", TRAINS, ids=lambda p: p.stem)
def test_train_imports_in_si(path):
    raw = json.loads(path.read_text())
    train = load_ttobench_train(path)
    assert train.mass_kg == raw["mass"]["value"]
    assert train.rotating_mass_factor == pytest.approx(1 + raw["rho"]["value"] / 100)
    assert train.traction.max_power_w == pytest.approx(raw["max traction power"]["value"] * 1e3)
    a_max = raw.get("max acceleration", {}).get("value", np.inf)
    assert train.traction.max_force_n == pytest.approx(
        min(raw["max traction force"]["value"] * 1e3, train.mass_kg * train.rotating_mass_factor * a_max))
    d_max = raw.get("max deceleration", {}).get("value", np.inf)
    braking = train.electric_brake.max_force_n + train.pneumatic_brake_force_n
    assert braking <= train.mass_kg * train.rotating_mass_factor * d_max + 1e-6
    assert train.davis.a_n == pytest.approx(raw["rolling resistance r0"]["value"] * 1e3)
    assert train.davis.b_n_per_mps == pytest.approx(raw["rolling resistance r1"]["value"] * 1e3 * 3.6)
    assert train.davis.c_n_per_mps2 == pytest.approx(raw["rolling resistance r2"]["value"] * 1e3 * 3.6**2)
    assert train.traction_efficiency(1e6) == pytest.approx(raw["efficiency traction"]["value"] / 100)
    assert train.max_speed_mps == pytest.approx(raw["max speed"]["value"] / 3.6)


def test_tunnel_resistance_applies_inside_tunnels_only():
    line = load_ttobench_track(TTOBENCH / "tracks" / "00_reference_with_tunnels.json")
    train = load_ttobench_train(TTOBENCH / "trains" / "CH_Stadler_FLIRT_TPF.json")
    sim = Simulator(line, train)
    c = sim.profile.terms(np.array([6000.0, 7600.0, 22000.0])).tunnel_c_n_per_mps2
    assert c[0] == 0.0
    assert c[1] == pytest.approx(0.0005579 * 1e3 * 3.6**2)       # 40 m^2 tunnel
    assert c[2] == pytest.approx(0.0011698 * 1e3 * 3.6**2)       # 24 m^2 tunnel
    plain = Simulator(load_ttobench_track(TTOBENCH / "tracks" / "00_reference.json"), train)
    t_tunnel = minimum_time_run(sim, 13_710.0, 48_531.0).trajectory
    t_plain = minimum_time_run(plain, 13_710.0, 48_531.0).trajectory
    assert t_tunnel.net_energy_j > t_plain.net_energy_j


@pytest.mark.parametrize("track, train", [("CH_StGallen_Wil", "CH_Stadler_FLIRT_TPF"),
                                          ("CH_Stadelhofen_Altstetten", "CH_Stadler_FLIRT_TPF"),
                                          ("00_reference", "CN_Beijing_Subway")])
def test_minimum_time_on_ttobench(track, train):
    line = load_ttobench_track(TTOBENCH / "tracks" / f"{track}.json")
    sim = Simulator(line, load_ttobench_train(TTOBENCH / "trains" / f"{train}.json"))
    s0, s1 = line.stations[0].position_m, line.stations[1].position_m
    traj = minimum_time_run(sim, s0, s1).trajectory
    assert traj.status == "stopped" and traj.max_overspeed_mps <= 0.0
    assert abs(traj.final_position_m - s1) < 1.0


def test_bad_ttobench_files(tmp_path):
    raw = json.loads((TTOBENCH / "trains" / "CH_Stadler_FLIRT_TPF.json").read_text())
    raw["mass"]["unit"] = "lb"   # t and kg are TTOBench's (tests/io/test_ttobench_units.py)
    bad = tmp_path / "train.json"
    bad.write_text(json.dumps(raw))
    with pytest.raises(InputError, match=r"mass.unit: unknown unit 'lb' for a mass: give one of kg, t"):
        load_ttobench_train(bad)
    track = json.loads((TTOBENCH / "tracks" / "00_reference.json").read_text())
    track["speed limits"]["units"]["velocity"] = "mph"
    bad = tmp_path / "track.json"
    bad.write_text(json.dumps(track))
    with pytest.raises(InputError, match="speed limits.units.velocity"):
        load_ttobench_track(bad)
    bad.write_text("{not json")
    with pytest.raises(InputError, match="not valid JSON"):
        load_ttobench_track(bad)

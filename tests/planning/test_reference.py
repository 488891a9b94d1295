"""The independent reference (planning/reference/): its integrator against the engine on the same
commands, its convergence under refinement, its exact final stop, its answer re-simulated by the
engine, and the one definition of the gap (planning/gap.py)."""

import dataclasses
import json

import numpy as np
import pytest
import yaml
from factories import flat_line, simple_train

from train_advisory.app.cli import main
from train_advisory.io import resources as bundled
from train_advisory.model.line import Direction, Tunnel
from train_advisory.model.train import TunnelResistance
from train_advisory.model.wind import WindProfile
from train_advisory.planning.gap import certify, gap_pct
from train_advisory.planning.minimum_time import minimum_time_run
from train_advisory.planning.problem import JourneyProblem
from train_advisory.planning.reference import GRIDS, GridSettings, ReferenceProblem, simulate_command, solve_reference
from train_advisory.sim.simulator import Simulator

TTO = bundled.config_dir() / "ttobench"
ENERGY_PCT = 0.1    # the agreement required on the same command: energy within 0.1 %,
TIME_S = 0.5        # time within 0.5 s


def _hilly(wind: bool = True, effects: bool = False, back: bool = False) -> Simulator:
    """12 km of 15-20 permil ramps, two curves, a 100 km/h restriction and a tunnel, with a
    varying wind; optionally every effect beyond the paper, optionally run back (towards
    decreasing chainage: the wind and the wind offset, both along the chainage, change sign)."""
    line = flat_line(12_000.0, gradients=((0, 0), (1500, 15), (3500, -20), (6000, 8), (8500, -12), (10_000, 0)),
                     curves=((1000, 2600, 1200), (6200, 7800, 700)), limits=((0, 160), (5000, 100), (6500, 160)))
    line = dataclasses.replace(line, tunnels=(Tunnel(2500.0, 3600.0, 60.0),))
    train = simple_train(tunnel_resistance=(TunnelResistance(40.0, 9.0), TunnelResistance(80.0, 4.0)))
    if effects:
        train = train.with_effects(tunnel_extra_c_n_per_mps2=3.0, mass_offset_kg=12_000.0, aux_per_traction_power=0.02,
                                   regen_max_power_w=3e6, wind_offset_mps=-2.0, adhesion_max_force_n=180e3,
                                   traction_efficiency_per_mps=4e-4)
    w = WindProfile.from_arrays([0.0, 4000.0, 12_000.0], [-6.0, 9.0, 3.0]) if wind else None
    return Simulator(line.in_direction(Direction.DECREASING) if back else line, train, w)


def _command(n: int, fractions=(0.3, 0.25, 0.2), levels=(1.0, 0.45, 0.0, -0.35)) -> np.ndarray:
    """Power, part power, coast, then brake for the rest."""
    cuts = np.cumsum([int(f * n) for f in fractions])
    u = np.full(n, levels[-1])
    u[:cuts[0]] = levels[0]
    u[cuts[0]:cuts[1]] = levels[1]
    u[cuts[1]:cuts[2]] = levels[2]
    return u


def _both(problem: JourneyProblem, u: np.ndarray, substeps: int = 4):
    engine = problem.simulate(u, time_limit_s=problem.start_time_s + 10_000.0)
    own = simulate_command(ReferenceProblem.of(problem), u, substeps)
    return engine, own


@pytest.fixture(scope="module")
def default_problem(bundled):
    return JourneyProblem(bundled["sim"], bundled["origin_m"], bundled["destination_m"],
                          bundled["journey"].scheduled_running_time_s)


CASES = {
    "bundled line, from a stand": lambda b: (JourneyProblem(b["sim"], b["origin_m"], b["origin_m"] + 60_000.0, 2000.0),
                                              (0.3, 0.4, 0.2), (1.0, 0.55, 0.0, -0.4)),
    "bundled line, moving start mid-segment": lambda b: (
        JourneyProblem(b["sim"], b["origin_m"] + 10_130.0, b["origin_m"] + 40_000.0, 2000.0, start_speed_mps=62.0,
                       segment_origin_m=b["origin_m"]), (0.2, 0.5, 0.2), (1.0, 0.3, 0.0, -1.0)),
    "hilly line with wind and a tunnel": lambda b: (JourneyProblem(_hilly(), 0.0, 11_000.0, 2000.0,
                                                                   segment_length_m=250.0), (0.25, 0.25, 0.2),
                                                    (1.0, 0.5, 0.0, -0.6)),
    "hilly line, every effect": lambda b: (JourneyProblem(_hilly(effects=True), 0.0, 11_000.0, 2000.0,
                                                          segment_length_m=250.0), (0.2, 0.3, 0.2),
                                           (0.9, 0.6, 0.0, -0.6)),
    "hilly line run back, every effect": lambda b: (JourneyProblem(_hilly(effects=True, back=True), 0.0, 11_000.0,
                                                                   2000.0, segment_length_m=250.0), (0.2, 0.3, 0.2),
                                                    (0.9, 0.6, 0.0, -0.6)),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_the_reference_integrator_agrees_with_the_engine_on_the_same_command(case, bundled):
    problem, fractions, levels = CASES[case](bundled)
    u = _command(problem.n_segments, fractions, levels)
    engine, own = _both(problem, u)
    assert engine.status == "stopped" and own.status == "stopped", (engine.status, own.status)
    assert abs(own.energy_j / engine.net_energy_j - 1) * 100 < ENERGY_PCT
    assert abs(own.running_time_s - engine.running_time_s) < TIME_S
    assert abs(own.final_position_m - engine.final_position_m) < 1.0
    # measured: within 1e-5 % (8e-4 % with the effects: the regenerative cap's kink is not
    # stepped onto) and 0.1 ms; the models are the same, the code is not
    assert abs(own.energy_j / engine.net_energy_j - 1) * 100 < 1e-2
    assert abs(own.running_time_s - engine.running_time_s) < 0.01


def test_the_reference_integrator_converges_at_fourth_order(bundled):
    """Error against the engine (itself exact to ~1e-9 %) as the sub-steps per segment double."""
    problem, fractions, levels = CASES["hilly line with wind and a tunnel"](bundled)
    u = _command(problem.n_segments, fractions, levels)
    engine = problem.simulate(u, time_limit_s=10_000.0)
    rp = ReferenceProblem.of(problem)
    errors = [abs(simulate_command(rp, u, s).running_time_s - engine.running_time_s) for s in (1, 2, 4)]
    assert errors[1] < errors[0] / 8 and errors[2] < errors[1] / 8, errors


@pytest.fixture(scope="module")
def small_refinement(small_journey):
    return {name: solve_reference(small_journey, GRIDS[name]) for name in ("coarse", "medium", "fine")}


def test_the_reference_converges_under_grid_refinement(small_refinement):
    """St. Gallen - 15 km (FLIRT): measured 47.54, 47.49, 47.45 kWh (steps 0.05, 0.04 kWh; a
    0.125 m/s grid gives 47.446, so the fine grid's estimate 0.04 kWh is a fair bound)."""
    e = [small_refinement[g].energy_at_schedule_j for g in ("coarse", "medium", "fine")]
    steps = np.abs(np.diff(e))
    assert steps[1] < steps[0], e
    assert steps[1] < 0.002 * e[-1], e
    for ref in small_refinement.values():
        assert ref.scheduled_running_time_s - 1.0 < ref.running_time_s <= ref.scheduled_running_time_s


def test_the_reference_stops_exactly_and_the_engine_reruns_its_answer(small_journey, small_refinement):
    ref = small_refinement["fine"]
    own = simulate_command(ReferenceProblem.of(small_journey), ref.u, GRIDS["fine"].substeps)
    assert own.status == "stopped" and abs(own.final_position_m - small_journey.destination_m) < 2e-3
    assert abs(own.energy_j - ref.energy_j) < 1e-6 * ref.energy_j
    cert = certify(small_journey, GRIDS["fine"])
    assert cert.engine_residuals.feasible
    assert abs(cert.engine_residuals.final_position_error_m) < 0.05
    assert abs(cert.engine_energy_j / cert.reference.energy_j - 1) < 1e-5
    assert abs(cert.engine_running_time_s - cert.reference.running_time_s) < 0.01
    e = [r.energy_at_schedule_j for r in (cert.reference, cert.coarser, cert.coarsest)]
    assert cert.error_j == pytest.approx(max(abs(e[0] - e[1]), 0.5 * abs(e[1] - e[2])))


def test_the_gap_has_one_definition(small_journey):
    """The plan's net energy over the reference's, in % of the energy the reference's run draws
    (its engine run): a share of what is bought, meaningful where the net energy is not."""
    cert = certify(small_journey, GRIDS["coarse"])
    ref = cert.reference
    assert cert.drawn_energy_j > cert.engine_energy_j > 0.0   # it regenerates: the drawn energy is larger
    plan = ref.energy_at_schedule_j + 0.01 * cert.drawn_energy_j
    assert gap_pct(plan, cert) == pytest.approx(1.0)
    assert ref.energy_at_schedule_j == pytest.approx(
        ref.energy_j + ref.time_multiplier_j_per_s * (ref.running_time_s - ref.scheduled_running_time_s))
    with pytest.raises(TypeError, match="needs a Certificate"):
        gap_pct(plan, ref)


def test_the_reference_reproduces_optimal_control_structure_on_a_flat_track():
    line = flat_line(20_000.0, limit_kmh=200.0)
    sim = Simulator(line, simple_train(traction_efficiency=simple_train().traction_efficiency))
    t_min = minimum_time_run(sim, 0.0, 15_000.0).running_time_s
    problem = JourneyProblem(sim, 0.0, 15_000.0, 1.15 * t_min, segment_length_m=250.0)
    u = solve_reference(problem, GridSettings(0.5, 21, 2)).u
    # full power first, braking only at the end, and nothing but hold/coast (no braking) between
    assert u[0] > 0.99 and u[1] > 0.99
    braking = np.flatnonzero(u < -0.02)
    assert len(braking) >= 1 and braking[0] >= len(u) - 8
    assert np.all(np.diff(braking) == 1)                  # one braking phase, at the end
    middle = u[np.argmax(u < 0.99):braking[0]]
    assert np.all(middle >= -0.02)                         # hold (u > 0) and/or coast (u ~ 0)
    coast = np.abs(middle) <= 0.02
    assert np.sum(coast) >= 2                              # it coasts before braking
    assert np.all(coast[np.argmax(coast):])                # once coasting, it coasts to the brake


def test_the_reference_refuses_what_it_cannot_solve(default_problem):
    impossible = dataclasses.replace(default_problem, arrival_time_s=default_problem.start_time_s + 900.0)
    with pytest.raises(ValueError, match="cannot run in"):
        solve_reference(impossible, GRIDS["coarse"])


def test_optimize_reports_the_gap_by_its_one_definition(tmp_path):
    """``optimize --reference``: plan.json's gap is the plan's energy over the reference's
    schedule-corrected energy, with the reference's error estimate and the engine's run of it."""
    settings = tmp_path / "fast.yaml"
    settings.write_text(yaml.safe_dump({"popsize": 6, "seed": 1,
                                        "stages": [{"block_segments": 10, "sigma0": 0.05, "diagonal": False,
                                                    "max_iterations": 15}]}))
    out = tmp_path / "out"
    code = main(["optimize", "--from", "0", "--to", "20000", "--margin", "10", "--reference", "coarse",
                 "--settings", str(settings), "--out", str(out)])
    doc = json.loads((out / "plan.json").read_text())
    assert code == (0 if doc["totals"]["feasible"] else 1)   # the exit status says whether the plan met its tolerances
    t = doc["totals"]
    scheduled = doc["scheduled_arrival_s"] - doc["start_time_s"]
    assert t["gap_pct"] == pytest.approx(
        100 * (t["energy_kwh"] - t["reference_energy_kwh"]) / t["reference_drawn_energy_kwh"], abs=2e-3)
    assert t["reference_engine_feasible"] and t["reference_error_kwh"] >= 0.0
    assert t["reference_engine_energy_kwh"] == pytest.approx(t["reference_run_energy_kwh"], rel=1e-5)
    early_s = t["reference_running_time_s"] - scheduled
    assert t["reference_energy_kwh"] == pytest.approx(
        t["reference_run_energy_kwh"] + t["reference_time_price_kwh_per_s"] * early_s, abs=0.01)
    assert t["gap_error_pct"] == pytest.approx(100 * t["reference_error_kwh"] / t["reference_drawn_energy_kwh"],
                                               abs=2e-3)

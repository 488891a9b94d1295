"""On time with a known probability: the parameter uncertainty from a calibration report, its
draws, the Monte Carlo of a plan (against an independent one on the same draws) and the chance
constraint (docs/optimiser.md, "On time with a known probability")."""

import dataclasses
import json
import math

import numpy as np
import pytest

from train_advisory.calibration.effects import library
from train_advisory.calibration.identification import CALIBRATED
from train_advisory.errors import InputError
from train_advisory.io import resources as bundled
from train_advisory.model.train import Davis, LinearEfficiency
from train_advisory.planning.feasible_start import feasible_start
from train_advisory.planning.on_time import (
    GRID_M,
    LATE_LIMIT_S,
    delayed_command,
    follow_plan,
    monte_carlo,
    optimize_on_time,
    plan_on_time_probability,
)
from train_advisory.planning.optimizer import OptimizerSettings, optimize
from train_advisory.planning.plan import Plan
from train_advisory.planning.uncertainty import KNOWN_PARAMETERS, DriverModel, ParameterUncertainty, draw

# the phase search shortened: the chance constraint is tested, not the optimiser
SETTINGS = dataclasses.replace(OptimizerSettings.load(bundled.config_dir() / "optimizer.yaml"), phase_iterations=40)
NAMES = ("a_n", "b_n_per_mps", "c_n_per_mps2", "mass_offset_kg")


def spread(train, share: float) -> ParameterUncertainty:
    """Davis A, B, C and the mass each known to ``share`` of the train's value, uncorrelated."""
    d = train.davis
    std = np.array([d.a_n, d.b_n_per_mps, d.c_n_per_mps2, train.mass_kg]) * share
    return ParameterUncertainty(NAMES, std, np.eye(len(NAMES)))


def scaled_davis(train, factor: float):
    d = train.davis
    return train.replace(davis=Davis(d.a_n * factor, d.b_n_per_mps * factor, d.c_n_per_mps2 * factor))


def report(tmp_path, names=NAMES, std=None, rho=None, name="report.json"):
    std = {n: 1.0 for n in names} if std is None else std
    rho = np.eye(len(names)).tolist() if rho is None else rho
    path = tmp_path / name
    path.write_text(json.dumps({"parameters": {"std_with_effects": std,
                                               "correlation_matrix": {"names": list(names), "rho": rho}}}))
    return path


@pytest.fixture(scope="module")
def timetable(small_journey):
    """The small journey driven as the timetable says (a command the Monte Carlo can run)."""
    u = feasible_start(small_journey).u
    return u, small_journey.simulate(u)


# -- the report and its checks ----------------------------------------------------------------------
def test_the_bundled_report_loads_and_names_what_calibration_writes():
    unc = ParameterUncertainty.load(bundled.calibration_report_path())
    assert unc.names[:8] == CALIBRATED and "tunnel_extra_c_n_per_mps2" in unc.names
    assert np.all(unc.std > 0) and np.allclose(unc.correlation, unc.correlation.T)
    assert unc.calibrated["c_n_per_mps2"] == pytest.approx(5.8647, abs=1e-3)
    # every name the calibration can write is one the draws can apply
    names = set(CALIBRATED) | {p.name for c in library(bundled.journey_setup()[2]) for p in c.parameters}
    assert names <= set(KNOWN_PARAMETERS)


def test_draws_are_seeded_correlated_and_clipped():
    unc = ParameterUncertainty.load(bundled.calibration_report_path())
    train = bundled.journey_setup()[2]
    a, b = draw(unc, train, 4000, seed=3), draw(unc, train, 4000, seed=3)
    assert np.array_equal(a.values, b.values) and np.array_equal(a.reaction_delay_s, b.reaction_delay_s)
    assert not np.array_equal(a.values, draw(unc, train, 4000, seed=4).values)
    i, j = unc.names.index("a_eta"), unc.names.index("b_eta")
    rho = np.corrcoef(a.values[:, i], a.values[:, j])[0, 1]
    assert rho == pytest.approx(unc.correlation[i, j], abs=0.03)       # -0.92 in the report
    assert np.std(a.values[:, unc.names.index("c_n_per_mps2")]) == pytest.approx(
        unc.std[unc.names.index("c_n_per_mps2")], rel=0.05)
    # the tunnel drag is drawn around the nominal train's 0 and clipped there: about half the draws
    tunnel = a.values[:, unc.names.index("tunnel_extra_c_n_per_mps2")]
    assert tunnel.min() == 0.0 and 0.4 < a.clipped / a.n < 0.6
    assert a.train(0).effects.tunnel_extra_c_n_per_mps2 == tunnel[0]
    assert 0.0 <= a.reaction_delay_s.min() and a.reaction_delay_s.max() <= 2.0
    assert np.mean(a.reaction_delay_s) == pytest.approx(1.0, abs=0.05)


def test_an_efficiency_line_is_clipped_within_its_range_at_full_power(small_journey):
    train = small_journey.sim.train.replace(traction_efficiency=LinearEfficiency(0.0, 0.98))
    unc = ParameterUncertainty(("b_eta",), np.array([0.05]), np.eye(1))
    d = draw(unc, train, 500, seed=1)
    eta_max = [d.train(i).traction_efficiency(train.traction.max_power_w) for i in range(d.n)]
    assert max(eta_max) <= 1.0 + 1e-12 and d.clipped > 50


BAD_REPORTS = {
    "missing std": (dict(std={"a_n": 1.0, "b_n_per_mps": 1.0, "c_n_per_mps2": 1.0}),
                    "parameters.std_with_effects.mass_offset_kg", "missing"),
    "NaN std": (dict(std={"a_n": 1.0, "b_n_per_mps": math.nan, "c_n_per_mps2": 1.0, "mass_offset_kg": 1.0}),
                "parameters.std_with_effects.b_n_per_mps", "NaN"),
    "infinite std": (dict(std={"a_n": 1.0, "b_n_per_mps": 1.0, "c_n_per_mps2": math.inf, "mass_offset_kg": 1.0}),
                     "parameters.std_with_effects.c_n_per_mps2", "infinite"),
    "negative std": (dict(std={"a_n": -2.0, "b_n_per_mps": 1.0, "c_n_per_mps2": 1.0, "mass_offset_kg": 1.0}),
                     "parameters.std_with_effects.a_n", ">= 0"),
    "not symmetric": (dict(rho=[[1, 0.5, 0, 0], [0.1, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]),
                      "parameters.correlation_matrix.rho", "not symmetric"),
    "not semidefinite": (dict(rho=[[1, 0.9, 0.9, 0], [0.9, 1, -0.9, 0], [0.9, -0.9, 1, 0], [0, 0, 0, 1]]),
                         "parameters.correlation_matrix.rho", "not positive semidefinite"),
    "diagonal not 1": (dict(rho=[[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]),
                       "parameters.correlation_matrix.rho", "diagonal"),
    "wrong shape": (dict(rho=[[1, 0], [0, 1]]), "parameters.correlation_matrix.rho", "4 x 4"),
    "unknown name": (dict(names=("a_n", "b_n_per_mps", "c_n_per_mps2", "flux_capacitance"),
                          std={"a_n": 1.0, "b_n_per_mps": 1.0, "c_n_per_mps2": 1.0, "flux_capacitance": 1.0}),
                     "parameters.correlation_matrix.names", "unknown parameter 'flux_capacitance'"),
}


@pytest.mark.parametrize("kind", sorted(BAD_REPORTS))
def test_a_bad_report_names_the_file_and_the_field(tmp_path, kind):
    changes, field, problem = BAD_REPORTS[kind]
    path = report(tmp_path, **changes)
    with pytest.raises(InputError) as err:
        ParameterUncertainty.load(path)
    assert err.value.source == str(path) and err.value.field == field and problem in err.value.problem


def test_a_report_without_a_correlation_matrix_or_parameters_is_refused(tmp_path):
    path = tmp_path / "r.json"
    path.write_text(json.dumps({"parameters": {"std": {"a_n": 1.0},
                                               "correlation_matrix": {"names": ["a_n"], "rho": None}}}))
    with pytest.raises(InputError, match="correlation_matrix.rho: missing"):
        ParameterUncertainty.load(path)
    path.write_text(json.dumps({"runs": {}}))
    with pytest.raises(InputError, match="parameters: missing key"):
        ParameterUncertainty.load(path)


def test_a_bad_driver_model_or_draw_count_is_refused():
    with pytest.raises(InputError, match="reaction_delay_s"):
        DriverModel(reaction_delay_s=-1.0)
    with pytest.raises(InputError, match="speed_band_mps"):
        DriverModel(speed_band_mps=math.nan)
    unc = ParameterUncertainty(("a_n",), np.array([1.0]), np.eye(1))
    with pytest.raises(InputError, match="whole number"):
        draw(unc, bundled.journey_setup()[2], 0)


# -- the Monte Carlo ---------------------------------------------------------------------------------
def test_the_monte_carlo_matches_an_independent_one_on_the_same_draws(small_journey, timetable):
    """Each drawn train built here from the drawn values, simulated by a plain Simulator one by one,
    on time counted here from the tolerances: the same count."""
    problem = small_journey
    u, traj = timetable
    train = problem.sim.train
    draws = draw(spread(train, 0.02), train, 300, seed=5, driver=DriverModel(reaction_delay_s=2.0))
    mc = monte_carlo(problem, u, draws, plan_trajectory=traj)
    assert mc.draws == 300 and 0.05 < mc.on_time_probability < 0.95     # a count that can be wrong
    tol = problem.tolerances
    count, arrivals = 0, []
    for values, delay in zip(draws.values, draws.reaction_delay_s):
        a, b, c, dm = values
        drawn = train.replace(davis=Davis(a, b, c)).with_effects(mass_offset_kg=dm)
        cmd = delayed_command(problem, u, traj, delay)
        run = problem.sim.with_train(drawn).run_batch(
            cmd[None], segment_start_m=problem.segment_start_m, segment_length_m=GRID_M, start_m=problem.start_m,
            start_time_s=problem.start_time_s + delay, time_limit_s=problem.arrival_time_s + LATE_LIMIT_S,
            stop_at_m=problem.destination_m, adapt_segments=int(problem.stop_adaptation_m / GRID_M))
        late = float(run.arrival_time_s[0]) - problem.arrival_time_s
        arrivals.append(late)
        count += (abs(late) <= tol.arrival_time_s
                  and abs(float(run.final_position_m[0]) - problem.destination_m) <= tol.final_position_m
                  and float(run.final_speed_mps[0]) <= tol.final_speed_mps)
    assert int(np.count_nonzero(mc.on_time)) == count
    assert np.allclose(mc.arrival_error_s, arrivals)
    q = mc.arrival_error_quantiles_s
    assert q.p05 < q.p50 < q.p95 and mc.energy_quantiles_kwh.p05 < mc.energy_mean_kwh < mc.energy_quantiles_kwh.p95


def test_without_spread_or_delay_every_draw_is_the_plan(small_journey, timetable):
    problem = small_journey
    u, traj = timetable
    none = ParameterUncertainty(("a_n",), np.zeros(1), np.eye(1))
    mc = monte_carlo(problem, u, draw(none, problem.sim.train, 20, driver=DriverModel(0.0)), plan_trajectory=traj)
    assert mc.on_time_probability == 1.0
    assert np.ptp(mc.arrival_error_s) == 0.0 and abs(mc.arrival_error_s[0] - (traj.arrival_time_s -
                                                                             problem.arrival_time_s)) < 1.0
    assert np.all(np.abs(mc.final_position_error_m) <= problem.tolerances.final_position_m)


def test_the_replanners_call_takes_a_plan_and_says_its_figures(small_journey, timetable):
    problem = small_journey
    u, traj = timetable
    plan = Plan.from_command(problem, u, traj)
    mc = plan_on_time_probability(problem, plan, spread(problem.sim.train, 0.01), draws=50, seed=2)
    again = plan_on_time_probability(problem, plan, spread(problem.sim.train, 0.01), draws=50, seed=2)
    assert mc.draws == 50 and np.array_equal(mc.arrival_error_s, again.arrival_error_s)
    summary = mc.summary()
    assert summary["on_time_probability"] == round(mc.on_time_probability, 4) and summary["on_time_draws"] == 50


def test_the_open_loop_is_close_to_the_advice_follower_itself(small_journey, timetable):
    """The Monte Carlo's open loop against the AdviceFollower in closed loop, on a few draws of a
    small spread (where the follower's band is rarely left): the arrivals within 2 s."""
    problem = small_journey
    u, traj = timetable
    draws = draw(spread(problem.sim.train, 0.003), problem.sim.train, 4, seed=1, driver=DriverModel(1.0))
    mc = monte_carlo(problem, u, draws, plan_trajectory=traj)
    diff = []
    for i in range(draws.n):
        closed = follow_plan(problem, u, traj, draws, i)
        assert closed.status == "stopped"
        diff.append(closed.arrival_time_s - problem.arrival_time_s - mc.arrival_error_s[i])
    assert np.max(np.abs(diff)) < 2.0


# -- the chance constraint ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def slow_train_plans(small_journey):
    """The deterministic plan, and draws of a train with 3 % more running resistance than the
    plan's (late on most draws)."""
    det = optimize(small_journey, SETTINGS)
    slower = scaled_davis(small_journey.sim.train, 1.03)
    return det, draw(spread(slower, 0.01), slower, 200, seed=1, driver=DriverModel(0.5))


def test_the_chance_constrained_plan_meets_its_target_and_costs_the_reserve(small_journey, slow_train_plans):
    det, draws = slow_train_plans
    found = optimize_on_time(small_journey, SETTINGS, draws, 0.9, deterministic=det)
    assert found.deterministic_on_time.on_time_probability < 0.9      # the constraint has work to do
    assert found.met and found.on_time.on_time_probability >= 0.9
    assert 0.0 < found.time_reserve_s < small_journey.tolerances.arrival_time_s
    assert found.result.residuals.feasible and found.result.driveability.meets_rule
    assert found.result.energy_kwh >= det.energy_kwh and found.reserve_cost_kwh >= 0.0
    assert found.reserve_cost_pct == pytest.approx(100 * found.reserve_cost_kwh / det.energy_kwh)
    # its own Monte Carlo, again on the same draws
    again = monte_carlo(found.problem, found.result.u, draws, plan_trajectory=found.result.trajectory)
    assert again.on_time_probability == found.on_time.on_time_probability
    assert [s.time_reserve_s for s in found.steps][0] == 0.0 and len(found.steps) >= 2


def test_a_target_no_reserve_can_meet_is_reported(small_journey, slow_train_plans):
    det, _ = slow_train_plans
    much_slower = scaled_davis(small_journey.sim.train, 1.3)    # about 50 s late
    draws = draw(spread(much_slower, 0.01), much_slower, 50, seed=1)
    found = optimize_on_time(small_journey, SETTINGS, draws, 0.9, deterministic=det)
    assert not found.met and found.on_time.on_time_probability < 0.9
    assert "no reserve under" in found.reason and "arrival tolerance" in found.reason
    with pytest.raises(ValueError, match=r"\(0, 1\)"):
        optimize_on_time(small_journey, SETTINGS, draws, 1.0, deterministic=det)

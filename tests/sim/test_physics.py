"""Physics truths of the model and the integrator (no snapshots)."""

import dataclasses

import numpy as np
import pytest
from factories import flat_line, simple_train

from train_advisory.model.command import SegmentCommand
from train_advisory.model.track_profile import car_offsets_m, cell_at
from train_advisory.model.train import Davis
from train_advisory.planning.minimum_time import minimum_time_run
from train_advisory.sim import kernel
from train_advisory.sim.simulator import Simulator
from train_advisory.units import STANDARD_GRAVITY_MPS2 as G


def test_energy_balance_over_a_whole_run(bundled):
    """traction work = kinetic + potential + resistance + braking work, on the bundled journey."""
    sim, train = bundled["sim"], bundled["train"]
    traj = minimum_time_run(sim, bundled["origin_m"], bundled["destination_m"]).trajectory
    kinetic = 0.5 * train.mass_kg * train.rotating_mass_factor * (traj.final_speed_mps**2 - traj.speed_mps[0] ** 2)
    potential = -traj.weight_work_j
    balance = (traj.traction_work_j - kinetic - potential - traj.resistance_work_j - traj.electric_brake_work_j
               - traj.pneumatic_brake_work_j)
    assert traj.traction_work_j > 1e9
    assert traj.electric_brake_work_j > 0 and abs(potential) > 1e8
    assert abs(balance) < 1e-4 * traj.traction_work_j


def test_weight_work_matches_the_altitude_of_every_car(bundled):
    """The work of the weight equals m g times the mean altitude change of the car centres."""
    sim, train, line = bundled["sim"], bundled["train"], bundled["line"]
    traj = minimum_time_run(sim, bundled["origin_m"], bundled["destination_m"]).trajectory
    offsets = car_offsets_m(train.length_m, train.cars)
    dh = np.mean(line.altitude_m(traj.final_position_m - offsets) - line.altitude_m(traj.position_m[0] - offsets))
    expected = -train.mass_kg * G * dh
    assert abs(dh) > 10.0
    assert traj.weight_work_j == pytest.approx(expected, rel=2e-3)


def _coast_speed_at(dt_s: float, t_end_s: float = 120.0) -> float:
    line = flat_line(200_000.0)
    train = simple_train(mass_kg=100_000.0, davis=Davis(5000.0, 500.0, 50.0))
    sim = Simulator(line, train, dt_s=dt_s)
    traj = sim.run(SegmentCommand.constant(0.0, line.length_m, 0.0), 0.0, start_speed_mps=80.0,
                   time_limit_s=t_end_s)
    assert traj.status == "time_limit"
    return traj.final_speed_mps


def test_rk4_converges_at_fourth_order_on_a_smooth_case():
    reference = _coast_speed_at(0.01)
    errors = [abs(_coast_speed_at(dt) - reference) for dt in (4.0, 2.0, 1.0)]
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert errors[-1] > 0
    assert np.all(orders > 3.6) and np.all(orders < 4.4), orders


def test_coasting_with_only_a_matches_the_closed_form():
    line = flat_line(100_000.0)
    train = simple_train(davis=Davis(20_000.0, 0.0, 0.0))
    v0 = 50.0
    traj = Simulator(line, train).run(SegmentCommand.constant(0.0, line.length_m, 0.0), 0.0, start_speed_mps=v0)
    m_eff = train.mass_kg * train.rotating_mass_factor
    assert traj.status == "stopped"
    assert traj.running_time_s == pytest.approx(v0 * m_eff / 20_000.0, abs=1e-6)
    assert traj.final_position_m == pytest.approx(v0**2 * m_eff / (2 * 20_000.0), abs=0.01)
    # v(t) linear in between
    np.testing.assert_allclose(traj.speed_mps, v0 - 20_000.0 / m_eff * traj.t_s, atol=1e-9)


@pytest.mark.parametrize("permil, start_speed_mps", [(-10.0, 50.0), (-25.0, 110.0)])
def test_coasting_downhill_reaches_the_equilibrium_speed(permil, start_speed_mps):
    line = flat_line(700_000.0, gradients=[(0.0, permil)])
    train = simple_train()
    sin_t = permil / 1000 / np.sqrt(1 + (permil / 1000) ** 2)
    a, b, c = train.davis.a_n, train.davis.b_n_per_mps, train.davis.c_n_per_mps2
    # A + B v + C v^2 = -m g sin(theta)
    v_eq = (-b + np.sqrt(b * b - 4 * c * (a + train.mass_kg * G * sin_t))) / (2 * c)
    traj = Simulator(line, train).run(SegmentCommand.constant(0.0, line.length_m, 0.0), 1000.0,
                                      start_speed_mps=start_speed_mps, time_limit_s=6000.0)
    assert traj.final_speed_mps == pytest.approx(v_eq, abs=0.01)


def test_full_power_uphill_reaches_the_balancing_speed():
    line = flat_line(400_000.0, gradients=[(0.0, 15.0)])
    train = simple_train()
    traj = Simulator(line, train).run(SegmentCommand.constant(0.0, line.length_m, 1.0), 1000.0,
                                      start_speed_mps=30.0, time_limit_s=3000.0)
    v = traj.final_speed_mps
    sin_t = 0.015 / np.sqrt(1 + 0.015**2)
    resist = train.davis.a_n + train.davis.b_n_per_mps * v + train.davis.c_n_per_mps2 * v * v
    assert min(train.traction.max_force_n, train.traction.max_power_w / v) == pytest.approx(
        resist + train.mass_kg * G * sin_t, rel=1e-4)


def test_gradient_force_ramps_over_the_train_length():
    """A gradient change at 1000 m: the weight force grows car by car as they pass it."""
    line = flat_line(5000.0, gradients=[(0.0, 0.0), (1000.0, 20.0)])
    train = simple_train()
    sim = Simulator(line, train)
    sin_t = 0.02 / np.sqrt(1 + 0.02**2)
    head = np.arange(900.0, 1300.0, 1.0)
    mean_sin = sim.profile.terms(head).sin_slope
    assert np.all(mean_sin[head <= 1000.0 + 10.0 - 1] == 0.0)   # first car centre still before it
    assert np.all(mean_sin[head >= 1000.0 + 190.0 + 1] == pytest.approx(sin_t))
    assert np.all(np.diff(mean_sin) >= 0)
    assert mean_sin[head == 1100.0 + 0.5 - 0.5][0] == pytest.approx(0.5 * sin_t, abs=0.1 * sin_t)
    # and through the kernel: the force on the whole train at those positions
    weights = np.array([kernel.resistance_at(sim.params, sim.effects, sim.cells, s, 0.0)[1] for s in head])
    np.testing.assert_allclose(weights, -train.mass_kg * G * mean_sin, rtol=1e-12)


def test_curve_resistance_is_summed_per_car():
    line = flat_line(5000.0, curves=[(1000.0, 3000.0, 5000.0)])
    train = simple_train()
    sim = Simulator(line, train)

    def curve_force(s):
        return kernel.resistance_at(sim.params, sim.effects, sim.cells, s, 0.0)[0] - train.davis.a_n

    assert curve_force(900.0) == pytest.approx(0.0, abs=1e-9)
    assert curve_force(2000.0) == pytest.approx(train.mass_kg * G * 0.65 / 5000.0, rel=1e-9)
    assert curve_force(1100.0) == pytest.approx(0.5 * train.mass_kg * G * 0.65 / 5000.0, rel=0.11)


def _derivative(sim, s, v, u):
    out = np.zeros(kernel.N_STATE)
    accel = kernel.derivatives(sim.params, sim.effects, sim.cells, cell_at(sim.cells, s), s, v, u, out)
    return accel, out


def test_electric_brake_is_used_before_the_pneumatic_brake():
    train = simple_train()
    sim = Simulator(flat_line(), train)
    v = 60.0
    e_cap = min(train.electric_brake.max_force_n, train.electric_brake.max_power_w / v)
    total = e_cap + train.pneumatic_brake_force_n
    light = 0.9 * e_cap / total       # demand below the electric capacity
    _, out = _derivative(sim, 1000.0, v, -light)
    assert out[kernel.I_W_PBRAKE] == 0.0
    assert out[kernel.I_W_EBRAKE] == pytest.approx(light * total * v)
    _, out = _derivative(sim, 1000.0, v, -1.0)
    assert out[kernel.I_W_EBRAKE] == pytest.approx(e_cap * v)
    assert out[kernel.I_W_PBRAKE] == pytest.approx(train.pneumatic_brake_force_n * v)


def test_regeneration_sign_conventions():
    train = simple_train()
    sim = Simulator(flat_line(), train)
    _, coast = _derivative(sim, 1000.0, 60.0, 0.0)
    assert coast[kernel.I_E_CONS] == pytest.approx(train.aux_power_w) and coast[kernel.I_E_REGEN] == 0.0
    _, trac = _derivative(sim, 1000.0, 60.0, 0.5)
    p_mech = trac[kernel.I_W_TRACTION]
    eta = train.traction_efficiency(p_mech)
    assert trac[kernel.I_E_CONS] == pytest.approx(p_mech / eta + train.aux_power_w)
    _, brake = _derivative(sim, 1000.0, 60.0, -0.2)
    p_b = brake[kernel.I_W_EBRAKE]
    assert brake[kernel.I_E_CONS] == 0.0
    assert brake[kernel.I_E_REGEN] == pytest.approx(train.recovery_efficiency(p_b) * p_b - train.aux_power_w)
    # over a braking run: meters only go up, regeneration happens, power is negative while braking hard
    traj = sim.run(SegmentCommand.constant(0.0, 50_000.0, -0.2), 0.0, start_speed_mps=80.0)
    assert traj.status == "stopped"
    assert np.all(np.diff(traj.consumed_j) >= 0) and np.all(np.diff(traj.regenerated_j) >= 0)
    assert traj.regenerated_total_j > 0 and traj.power_w[0] < 0
    assert traj.net_energy_j == pytest.approx(np.trapezoid(traj.power_w, traj.t_s), rel=0.02)


def test_a_standing_train_does_not_roll_back():
    line = flat_line(10_000.0, gradients=[(0.0, 20.0)])
    sim = Simulator(line, simple_train())
    for u in (0.0, -1.0, 0.01):
        traj = sim.run(SegmentCommand.constant(0.0, line.length_m, u), 5000.0, start_speed_mps=0.0)
        assert traj.status == "stopped"
        assert traj.final_position_m == 5000.0 and np.all(traj.speed_mps >= 0.0)


def test_wind_changes_the_aerodynamic_force():
    from train_advisory.model.wind import WindProfile
    line = flat_line(100_000.0)
    train = simple_train()
    cmd = SegmentCommand.constant(0.0, line.length_m, 0.6)
    energies = {}
    for name, w in (("head", -10.0), ("calm", 0.0), ("tail", 10.0)):
        sim = Simulator(line, train, WindProfile.from_arrays([0.0], [w]))
        energies[name] = sim.run(cmd, 0.0, time_limit_s=900.0).final_position_m
    assert energies["head"] < energies["calm"] < energies["tail"]


def test_a_train_still_running_at_the_time_limit_is_stopped_there():
    line = flat_line(200_000.0)
    traj = Simulator(line, simple_train()).run(SegmentCommand.constant(0.0, line.length_m, 0.3), 0.0,
                                               time_limit_s=600.0)
    assert traj.status == "time_limit" and traj.arrival_time_s == pytest.approx(600.0)
    assert traj.final_speed_mps > 10.0


def test_the_batch_kernel_gives_the_single_run_results(bundled):
    sim, s0, s1 = bundled["sim"], bundled["origin_m"], bundled["destination_m"]
    n = SegmentCommand.n_segments(s0, s1, 200.0)
    rng = np.random.default_rng(1)
    u = np.clip(rng.normal(0.3, 0.5, size=(8, n)), -1, 1)
    batch = sim.run_batch(u, segment_start_m=s0, segment_length_m=200.0, start_m=s0, time_limit_s=1500.0)
    for i in range(len(u)):
        traj = sim.run(SegmentCommand(s0, 200.0, u[i]), s0, time_limit_s=1500.0)
        assert batch.final_position_m[i] == pytest.approx(traj.final_position_m, abs=1e-9)
        assert batch.arrival_time_s[i] == pytest.approx(traj.arrival_time_s, abs=1e-9)
        assert batch.net_energy_j[i] == pytest.approx(traj.net_energy_j, rel=1e-12)
        assert batch.max_overspeed_mps[i] == pytest.approx(traj.max_overspeed_mps, abs=1e-12)


def test_a_python_policy_matches_the_equivalent_command():
    line = flat_line(60_000.0)
    sim = Simulator(line, simple_train())
    traj_cmd = sim.run(SegmentCommand.constant(0.0, line.length_m, 0.7), 0.0, time_limit_s=300.0)
    traj_pol = sim.run(lambda s, v, t: 0.7, 0.0, time_limit_s=300.0)
    # the policy path holds u per control period, so after an event (the traction turning from
    # force to power limit) its steps are cut at the period ends: the same fourth-order
    # integration on another step grid, equal to 1e-9, not to the last bit
    assert traj_pol.final_position_m == pytest.approx(traj_cmd.final_position_m, rel=1e-9)
    assert traj_pol.net_energy_j == pytest.approx(traj_cmd.net_energy_j, rel=1e-9)


# -- ModelEffects: each term acts where it should, in the single run and in the batch kernel -------
def _cruise(train, line=None, start_speed_mps=60.0, u=0.6, seconds=120.0):
    line = line or flat_line()
    sim = Simulator(line, train)
    cmd = SegmentCommand.constant(1000.0, line.length_m, u)
    traj = sim.run(cmd, start_m=1000.0, start_speed_mps=start_speed_mps, time_limit_s=seconds)
    batch = sim.run_batch(cmd.u[None, :], segment_start_m=1000.0, segment_length_m=cmd.segment_length_m,
                          start_m=1000.0, start_speed_mps=start_speed_mps, time_limit_s=seconds)
    assert batch.final_speed_mps[0] == pytest.approx(traj.final_speed_mps, rel=1e-9)
    assert batch.net_energy_j[0] == pytest.approx(traj.net_energy_j, rel=1e-9)
    return traj


def test_model_effects_act_in_the_kernel():
    from train_advisory.model.line import Tunnel

    base = simple_train()
    ref = _cruise(base)
    tunnel_line = dataclasses.replace(flat_line(), tunnels=(Tunnel(1000.0, 20000.0, 100.0),))
    assert _cruise(base, tunnel_line).final_speed_mps == pytest.approx(ref.final_speed_mps, rel=1e-12)
    assert _cruise(base.with_effects(tunnel_extra_c_n_per_mps2=8.0), tunnel_line).final_speed_mps \
        < ref.final_speed_mps - 0.5
    assert _cruise(base.with_effects(mass_offset_kg=80e3), start_speed_mps=5.0).final_speed_mps \
        < _cruise(base, start_speed_mps=5.0).final_speed_mps - 1.0
    more_aux = _cruise(base.with_effects(aux_per_traction_power=0.05))
    assert more_aux.final_speed_mps == pytest.approx(ref.final_speed_mps)
    assert more_aux.net_energy_j == pytest.approx(ref.net_energy_j + 0.05 * ref.traction_work_j, rel=1e-3)
    headwind = _cruise(base.with_effects(wind_offset_mps=-10.0))
    assert headwind.final_speed_mps < ref.final_speed_mps - 0.3
    gripless = _cruise(base.with_effects(adhesion_max_force_n=100e3), start_speed_mps=2.0, u=1.0, seconds=20.0)
    full = _cruise(base, start_speed_mps=2.0, u=1.0, seconds=20.0)
    assert gripless.final_speed_mps < 0.6 * full.final_speed_mps
    better = _cruise(base.with_effects(traction_efficiency_per_mps=5e-4))
    assert better.net_energy_j < ref.net_energy_j and better.final_speed_mps == pytest.approx(ref.final_speed_mps)


@pytest.mark.parametrize("back", [False, True])
def test_the_wind_offset_is_a_wind_along_the_chainage_like_a_wind_file(back):
    """``wind_offset_mps`` is a constant wind along increasing chainage: a tailwind for
    a train running towards increasing chainage, a headwind for one running back — the same run as
    with a constant forecast of that wind, in either direction."""
    from train_advisory.model.line import Direction
    from train_advisory.model.wind import WindProfile

    line = flat_line(100_000.0)
    if back:
        line = line.in_direction(Direction.DECREASING)
    train = simple_train()
    cmd = SegmentCommand.constant(0.0, line.length_m, 0.6)
    offset = Simulator(line, train.with_effects(wind_offset_mps=8.0)).run(cmd, 0.0, time_limit_s=900.0)
    forecast = Simulator(line, train, WindProfile.from_arrays([0.0], [8.0])).run(cmd, 0.0, time_limit_s=900.0)
    calm = Simulator(line, train).run(cmd, 0.0, time_limit_s=900.0)
    assert offset.final_position_m == pytest.approx(forecast.final_position_m, rel=1e-9)
    assert offset.net_energy_j == pytest.approx(forecast.net_energy_j, rel=1e-9)
    # + along the chainage: pushes the train running that way, holds back the one running back
    assert (offset.final_position_m > calm.final_position_m + 50.0) is not back
    assert (offset.final_position_m < calm.final_position_m - 50.0) is back


def test_regeneration_cap_limits_the_power_fed_back_not_the_braking():
    base = simple_train()
    free = _cruise(base, start_speed_mps=70.0, u=-0.3, seconds=40.0)
    capped = _cruise(base.with_effects(regen_max_power_w=1.0e6), start_speed_mps=70.0, u=-0.3, seconds=40.0)
    assert capped.final_speed_mps == pytest.approx(free.final_speed_mps)
    assert capped.regenerated_total_j < free.regenerated_total_j
    to_catenary_w = -capped.power_w          # the cap is on what the catenary gets, after the auxiliaries
    assert to_catenary_w.max() <= 1.0e6 + 1.0
    assert to_catenary_w.max() == pytest.approx(1.0e6)


@pytest.mark.parametrize("u, cap_w, catenary_w", [
    # P_B = 0.2 (F_Be,max(60) + F_Bp) 60 = 4.4 MW on the electric brake alone; eta_R = 0.794,
    # regenerated 3.4936 MW, the auxiliaries take 0.45 MW of it, 3.0436 MW are left for the catenary
    (-0.2, 2.0e6, 2.0e6),                    # capped: the catenary gets the cap
    (-0.2, 3.2e6, 3.0436e6),                 # a cap above the surplus does not bite (capping before the
                                             # auxiliaries would have given 3.2 - 0.45 = 2.75 MW)
    (-0.2, np.inf, 3.0436e6),
    # P_B = 0.01 ... = 220 kW, regenerated 165.484 kW < P_aux: the auxiliaries use all of it and draw
    # 284.516 kW more, even on a line that takes nothing back (cap 0)
    (-0.01, 0.0, -284.516e3),
])
def test_regeneration_cap_acts_on_the_power_sent_to_the_catenary(u, cap_w, catenary_w):
    """Hand computation: braking at a known power with auxiliaries and a cap, the catenary gets
    min(cap, eta_R P_B - P_aux) and the auxiliaries are fed first."""
    from train_advisory.model.energy import electric_power_w

    train = simple_train().with_effects(regen_max_power_w=cap_w)
    v = 60.0
    e_cap = min(160e3, 7e6 / v)
    p_b = -u * (e_cap + 250e3) * v
    assert p_b == pytest.approx(4.4e6 if u == -0.2 else 0.22e6)
    eta_r = 1e-8 * p_b + 0.75
    assert eta_r * p_b - 450e3 == pytest.approx(3.0436e6 if u == -0.2 else -284.516e3)
    # the energy model, and the engine (which inlines it) on the same state
    direct = electric_power_w(0.0, p_b, 450e3, 8.6e-9, 0.80, 1.0, 1e-8, 0.75, 1.0, 0.0, cap_w)
    assert -direct == pytest.approx(catenary_w)
    sim = Simulator(flat_line(), train)
    _, out = _derivative(sim, 1000.0, v, u)
    assert out[kernel.I_W_EBRAKE] == pytest.approx(p_b) and out[kernel.I_W_PBRAKE] == 0.0
    assert out[kernel.I_E_REGEN] - out[kernel.I_E_CONS] == pytest.approx(catenary_w)

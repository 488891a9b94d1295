"""The engine's event rules: fourth order through switches and breakpoints, overspeed inside a
step, stops on the last metre of the line, and one stepper for every path."""

from __future__ import annotations

import numpy as np
import pytest
from factories import flat_line, simple_train

from train_advisory.model.command import SegmentCommand
from train_advisory.model.line import CurveSection
from train_advisory.model.train import Capacity, Davis, LinearEfficiency, Train
from train_advisory.model.wind import WindProfile
from train_advisory.planning.feasible_start import feasible_start
from train_advisory.planning.minimum_time import minimum_time_run
from train_advisory.planning.problem import JourneyProblem
from train_advisory.sim import kernel
from train_advisory.sim.simulator import Simulator


def hilly_line():
    """Gradient changes every few hundred metres, a clothoid curve and a varying wind: every kind
    of breakpoint of the track terms."""
    grads = [(0.0, 0.0), (700.0, 12.0), (1500.0, -8.0), (2300.0, 20.0), (3100.0, -15.0), (4200.0, 5.0),
             (5600.0, 0.0)]
    line = flat_line(12_000.0, gradients=grads)
    curves = (CurveSection(1000.0, 1400.0, 0.0, 1 / 800.0), CurveSection(1400.0, 2600.0, 1 / 800.0, 1 / 800.0),
              CurveSection(2600.0, 3000.0, 1 / 800.0, 0.0))
    return line.__class__(**{**line.__dict__, "curves": curves})


SWITCHING = SegmentCommand(0.0, 250.0, np.array([1.0] * 6 + [0.35] * 5 + [0.0] * 6 + [0.8] * 3 + [-0.4] * 8
                                                 + [-1.0]))


def _final(sim, command):
    traj = sim.run(command, 0.0)
    assert traj.status == "stopped"
    return np.array([traj.final_position_m, traj.running_time_s, traj.net_energy_j])


def test_fourth_order_through_switches_and_gradient_changes():
    line, train = hilly_line(), simple_train()
    wind = WindProfile.from_arrays([0.0, 4000.0, 9000.0], [-6.0, 5.0, -3.0])
    ref = _final(Simulator(line, train, wind, dt_s=1 / 32), SWITCHING)
    errors = []
    for dt in (4.0, 2.0, 1.0, 0.5):
        errors.append(np.abs(_final(Simulator(line, train, wind, dt_s=dt), SWITCHING) - ref))
    errors = np.array(errors)
    floor = np.array([1e-6, 1e-7, 1e-6 * ref[2] * 1e-3])   # round-off of a 1e4 m, 1e3 s, 1e9 J run
    for q in range(3):
        for k in range(len(errors) - 1):
            if errors[k + 1, q] > 10 * floor[q]:
                # fourth order: about 16x per halving (at least 9x allowed for the step mix)
                assert errors[k, q] / errors[k + 1, q] > 9.0, (q, errors[:, q])
    # and dt = 0.5 s against 1/32 s: the engine's acceptance
    assert errors[-1, 0] < 0.5 and errors[-1, 1] < 0.05 and errors[-1, 2] < 2e-4 * ref[2]


def test_an_optimised_plan_is_dt_independent(bundled):
    """The default journey's start command at dt = 0.5 s and 1/16 s: within 0.5 m at the stop,
    0.05 s and 0.02 % energy (the old engine: 5.6 m, 0.29 s, 0.07 %)."""
    sim = bundled["sim"]
    problem = JourneyProblem(sim, bundled["origin_m"], bundled["destination_m"],
                             bundled["journey"].scheduled_running_time_s)
    start = feasible_start(problem)
    command = SegmentCommand(problem.segment_origin_m, problem.segment_length_m, start.u)
    coarse = sim.run(command, problem.start_m)
    fine = Simulator(sim.line, sim.train, dt_s=1 / 16).run(command, problem.start_m)
    assert coarse.status == fine.status == "stopped"
    assert abs(coarse.final_position_m - fine.final_position_m) < 0.5
    assert abs(coarse.running_time_s - fine.running_time_s) < 0.05
    assert abs(coarse.net_energy_j / fine.net_energy_j - 1) < 2e-4


def test_the_peak_of_a_step_is_found_by_its_interpolant():
    # v(t) = 10 + 2 t - t^2 on [0, 2]: peak 11 at t = 1, the ends 10 and 10
    v0, a0, v1, a1 = 10.0, 2.0, 10.0, -2.0
    assert kernel.peak_speed(v0, a0, v1, a1, 2.0) == pytest.approx(11.0, abs=1e-12)
    assert kernel.peak_speed(10.0, -1.0, 9.0, -1.0, 1.0) == 10.0          # monotone: the larger end


def test_overspeed_where_braking_starts_is_seen():
    """Full power up to a segment boundary, then full braking: the speed peaks at the boundary,
    between two step ends of a fixed-step integrator. The reported overspeed bounds the true one
    (a fine-step run's maximum)."""
    train = simple_train()
    line = flat_line(20_000.0, limit_kmh=150.0)
    u = np.array([1.0] * 7 + [-1.0] * 20)               # braking from 1400 m on
    command = SegmentCommand(0.0, 200.0, u)
    fine = Simulator(line, train, dt_s=1 / 64).run(command, 0.0)
    true_peak = float(np.max(fine.speed_mps))
    limit = float(line.speed_limits.values[0])
    for dt in (0.5, 1.0, 2.0):
        traj = Simulator(line, train, dt_s=dt).run(command, 0.0)
        # the step-end speeds of a fixed grid would miss the boundary; the events do not
        assert traj.max_overspeed_mps >= true_peak - limit - 1e-6
        assert traj.max_overspeed_mps == pytest.approx(true_peak - limit, abs=1e-4)


def test_overspeed_inside_a_smooth_step_is_bounded():
    """Coasting through a wind that turns from tailwind to headwind: the speed peaks inside a
    step; the step's interpolant sees the peak that the step ends miss."""
    train = simple_train(mass_kg=40_000.0)
    line = flat_line(20_000.0, limit_kmh=400.0)
    wind = WindProfile.from_arrays([0.0, 1500.0, 3000.0], [55.0, 55.0, -55.0])
    start_v = 22.0
    fine = Simulator(line, train, wind, dt_s=1 / 128).run(SegmentCommand.constant(0.0, 20_000.0, 0.0), 0.0,
                                                            start_speed_mps=start_v, time_limit_s=400.0)
    peak = float(np.max(fine.speed_mps))
    assert peak > start_v + 0.5                       # a real peak, not at the start
    coarse_sim = Simulator(line, train, wind, dt_s=4.0)
    traj = coarse_sim.run(SegmentCommand.constant(0.0, 20_000.0, 0.0), 0.0, start_speed_mps=start_v,
                          time_limit_s=400.0)
    ends = float(np.max(traj.speed_mps))
    limit = float(line.speed_limits.values[0])
    assert traj.max_overspeed_mps + limit >= peak - 2e-3
    assert traj.max_overspeed_mps + limit >= ends


def otc_line_and_train():
    """OptimalTrainControl.jl's time-optimal case: 300 m flat, unit mass, traction and braking
    min(3, 3/v) m/s^2, r = 6.75e-3 + 5e-5 v^2 per unit mass."""
    line = flat_line(300.0, limit_kmh=1000.0)
    train = Train(train_id="otc", name="unit mass", mass_kg=1.0, rotating_mass_factor=1.0, length_m=0.001, cars=1,
                  davis=Davis(6.75e-3, 0.0, 5e-5), traction=Capacity(3.0, 3.0), electric_brake=Capacity(3.0, 3.0),
                  pneumatic_brake_force_n=0.0, traction_efficiency=LinearEfficiency(0.0, 0.9),
                  recovery_efficiency=LinearEfficiency(0.0, 0.8), aux_power_w=0.0, curve_resistance_k_m=0.0)
    return line, train


def exact_bang_bang_time_s() -> float:
    """Full traction, then full braking to a stop at 300 m, by scipy with tight tolerances."""
    from scipy.integrate import solve_ivp
    from scipy.optimize import brentq

    def rhs(sign):
        def f(t, y):
            v = max(y[1], 0.0)
            force = min(3.0, 3.0 / v) if v > 0 else 3.0
            return [v, sign * force - 6.75e-3 - 5e-5 * v * v]
        return f

    def accelerate_to(s_switch):
        ev = lambda t, y: y[0] - s_switch   # noqa: E731
        ev.terminal = True
        sol = solve_ivp(rhs(1.0), (0, 100), [0.0, 0.0], events=ev, rtol=1e-12, atol=1e-12)
        return sol.t_events[0][0], sol.y_events[0][0]

    def brake_from(t0, y0):
        ev = lambda t, y: y[1]              # noqa: E731
        ev.terminal = True
        sol = solve_ivp(rhs(-1.0), (t0, t0 + 100), y0, events=ev, rtol=1e-12, atol=1e-12)
        return sol.t_events[0][0], sol.y_events[0][0][0]

    def stop_error(s_switch):
        t0, y0 = accelerate_to(s_switch)
        return brake_from(t0, y0)[1] - 300.0

    s_switch = brentq(stop_error, 100.0, 299.0, xtol=1e-10)
    t0, y0 = accelerate_to(s_switch)
    return brake_from(t0, y0)[0]


def test_a_stop_on_the_last_metre_of_the_line():
    pytest.importorskip("scipy")
    line, train = otc_line_and_train()
    sim = Simulator(line, train)
    run = minimum_time_run(sim, 0.0, 300.0)   # 95 % of the braking: the tracker's headroom
    traj = run.trajectory
    assert traj.status == "stopped"
    assert traj.final_position_m == pytest.approx(300.0, abs=0.5)
    exact = exact_bang_bang_time_s()
    assert traj.running_time_s == pytest.approx(exact, rel=0.01)
    # a plan to the last metre: feasible start and its simulation stop there too
    problem = JourneyProblem(sim, 0.0, 300.0, 1.05 * traj.running_time_s, segment_length_m=20.0)
    start = feasible_start(problem)
    assert start.residuals.feasible, start.residuals


def test_one_stepper_for_a_python_driver_and_the_kernel():
    """A Python policy that returns the segment command gives the kernel's segment run."""
    sim = Simulator(hilly_line(), simple_train())
    command = SWITCHING
    bounds = command.bounds_m

    def policy(s, v, t):
        k = min(max(int(np.searchsorted(bounds, s, side="right")) - 1, 0), len(command.u) - 1)
        return float(command.u[k])

    kernel_run = sim.run(command, 0.0)
    python_run = sim.run(policy, 0.0)
    # the policy decides once per dt, so it switches up to one step late: close, not equal
    assert python_run.status == "stopped"
    assert python_run.final_position_m == pytest.approx(kernel_run.final_position_m, abs=40.0)
    # with the same held command, advance() and the kernel are the same integrator
    x = sim.new_state(0.0)
    total = 0.0
    for _ in range(200):
        sample = sim.advance(x, 0.6, 0.5)
        total += sample.steps
    ref = sim.run(SegmentCommand.constant(0.0, 12_000.0, 0.6), 0.0, time_limit_s=100.0)
    assert x[kernel.I_T] == pytest.approx(100.0)
    assert x[kernel.I_S] == pytest.approx(ref.final_position_m, abs=1e-6)
    assert x[kernel.I_E_CONS] == pytest.approx(ref.consumed_total_j, rel=1e-9)


def test_effects_run_in_their_own_variant():
    train = simple_train()
    assert Simulator(flat_line(), train).effects is None
    heavy = train.with_effects(tunnel_extra_c_n_per_mps2=3.0)
    assert Simulator(flat_line(), heavy).effects is not None

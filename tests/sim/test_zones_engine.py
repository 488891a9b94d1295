"""The line's zones in the engine and the reference: neutral sections, regeneration-off zones,
power limits and low adhesion act exactly between their edges, keep RK4's fourth order, and the
reference's own implementation agrees with the engine's."""

from __future__ import annotations

import dataclasses

import numpy as np
from factories import flat_line, simple_train

from train_advisory.model.command import SegmentCommand
from train_advisory.model.energy import traction_power_for_pantograph_w
from train_advisory.model.zones import LineZones, LowAdhesion, PowerLimit, Span
from train_advisory.planning.reference.integrator import simulate_command
from train_advisory.planning.reference.problem import ReferenceProblem
from train_advisory.sim.simulator import Simulator
from train_advisory.units import STANDARD_GRAVITY_MPS2

ZONES = LineZones(neutral_sections=(Span(2000.0, 2300.0), Span(6000.0, 6150.0)),
                  regeneration_off=(Span(8500.0, 11000.0),), power_limits=(PowerLimit(3000.0, 4500.0, 1.5e6),),
                  low_adhesion=(LowAdhesion(9000.0, 10500.0, 0.06),))
COMMAND = SegmentCommand(0.0, 250.0, np.array([1.0] * 10 + [0.6] * 6 + [1.0] * 12 + [0.0] * 6 + [-0.7] * 4
                                              + [-1.0] * 30))


def zoned_line():
    return dataclasses.replace(flat_line(14_000.0, gradients=((0.0, 0.0), (5000.0, 8.0), (7000.0, -6.0))),
                               zones=ZONES)


def _final(sim, command=COMMAND):
    traj = sim.run(command, 0.0)
    assert traj.status == "stopped"
    return np.array([traj.final_position_m, traj.running_time_s, traj.net_energy_j])


def test_fourth_order_through_zone_edges():
    line, train = zoned_line(), simple_train()
    ref = _final(Simulator(line, train, dt_s=1 / 32))
    errors = np.array([np.abs(_final(Simulator(line, train, dt_s=dt)) - ref) for dt in (4.0, 2.0, 1.0, 0.5)])
    floor = np.array([1e-6, 1e-7, 1e-6 * ref[2] * 1e-3])
    for q in range(3):
        for k in range(len(errors) - 1):
            if errors[k + 1, q] > 10 * floor[q]:
                assert errors[k, q] / errors[k + 1, q] > 9.0, (q, errors[:, q])
    assert errors[-1, 0] < 0.5 and errors[-1, 1] < 0.05 and errors[-1, 2] < 2e-4 * abs(ref[2])


def test_each_zone_acts_between_its_edges_only():
    line, train = zoned_line(), simple_train()
    sim = Simulator(line, train, dt_s=0.25)
    traj = sim.run(COMMAND, 0.0)
    forces = sim.forces(traj)
    s, p = traj.position_m[:-1], traj.power_w[:-1]
    L = train.length_m
    # a neutral section: from the head's entry to the tail's exit, nothing at the pantograph
    for a, b in ((2000.0, 2300.0), (6000.0, 6150.0)):
        inside = (s >= a) & (s < b + L)
        assert inside.sum() > 3
        assert np.all(p[inside] == 0.0) and np.all(forces.traction_n[:-1][inside] == 0.0)
        before = (s > a - 100.0) & (s < a)
        assert np.all(p[before] > train.aux_power_w)     # powered up to the edge
    # a power limit: the pantograph power within it
    inside = (s >= 3000.0) & (s < 4500.0 + L)
    assert inside.sum() > 3 and p[inside].max() <= 1.5e6 * (1 + 1e-9)
    assert p[(s > 1000.0) & (s < 2000.0)].max() > 1.6e6      # and above it elsewhere
    # regeneration off: the electric brake acts (rheostatic), nothing comes back
    inside = (s >= 8500.0) & (s < 11000.0 + L)
    braking = inside & (forces.electric_brake_n[:-1] > 0.0)
    assert braking.sum() > 3 and np.all(p[braking] >= 0.0)
    # low adhesion: no force over adhesion x the adhesive weight while the train is on it
    inside = (s >= 9000.0) & (s < 10500.0 + L)
    cap = 0.06 * train.mass_kg * STANDARD_GRAVITY_MPS2
    total_brake = forces.electric_brake_n + forces.pneumatic_brake_n
    assert inside.sum() > 3
    assert np.all(total_brake[:-1][inside] <= cap * (1 + 1e-9)) and total_brake[:-1][inside].max() > 0.99 * cap
    assert total_brake[:-1][(s > 8600.0) & (s < 9000.0)].min() > 1.1 * cap     # braking harder before it


def test_pantograph_offsets_narrow_a_neutral_section():
    line = zoned_line()
    train = dataclasses.replace(simple_train(), pantograph_offsets_m=(40.0, 160.0))
    sim = Simulator(line, train)
    spans = sim.profile.unpowered_spans_m()
    assert spans[0] == (2040.0, 2460.0)       # the front pantograph enters, the rear one leaves


def test_power_cap_inverts_the_efficiency():
    train = simple_train()
    p_mech = traction_power_for_pantograph_w(train, 1.5e6)
    eff = train.traction_efficiency
    eta = (eff.slope_per_w * p_mech + eff.intercept) * train.traction_efficiency_factor
    assert abs(p_mech / eta + train.aux_power_w - 1.5e6) < 1.0
    assert traction_power_for_pantograph_w(train, train.aux_power_w * 0.5) == 0.0


def test_the_reference_agrees_with_the_engine_through_the_zones():
    """Two implementations of the zones (the engine's cell table, the reference's pieces) give the
    same energy and time for one command."""
    line, train = zoned_line(), simple_train()
    sim = Simulator(line, train, dt_s=0.25)
    bounds = np.arange(0.0, 13_750.0 + 1.0, 250.0)
    u = COMMAND.u[:len(bounds) - 1]
    engine = sim.run(SegmentCommand(0.0, 250.0, u), 0.0)
    rp = ReferenceProblem(line, train, None, bounds, 2000.0)
    ref = simulate_command(rp, u, substeps=16)
    assert abs(ref.energy_j - engine.net_energy_j) < 2e-3 * abs(engine.net_energy_j)
    assert abs(ref.running_time_s - engine.running_time_s) < 0.5

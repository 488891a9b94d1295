"""The minimum-time run and the timetable (baseline) driving built on it."""

import numpy as np
import pytest
from factories import flat_line, simple_train

from train_advisory.errors import InputError
from train_advisory.planning.minimum_time import minimum_time_run
from train_advisory.planning.timetable import timetable_run
from train_advisory.sim.simulator import Simulator


def test_minimum_time_run_never_exceeds_the_limit_and_stops_at_the_destination(bundled):
    sim = bundled["sim"]
    run = minimum_time_run(sim, bundled["origin_m"], bundled["destination_m"])
    traj = run.trajectory
    limit = sim.profile.speed_limit_mps(traj.position_m)
    assert traj.status == "stopped"
    assert np.all(traj.speed_mps <= limit + 1e-9)
    assert traj.max_overspeed_mps <= 0.0
    assert abs(traj.final_position_m - bundled["destination_m"]) < 1.0
    # it is a minimum-time run: wherever it is clearly below the ceiling it has full traction
    # (or is on a braking curve), it never coasts
    ceiling = np.interp(traj.position_m, run.ceiling_position_m, run.ceiling_speed_mps)
    below = (ceiling - traj.speed_mps > 1 / 3.6) & (traj.speed_mps > 0.5)
    assert np.mean((traj.u[below] > 0.999) | (traj.u[below] < 0)) > 0.97
    assert np.max(traj.speed_mps) > 0.99 * 320 / 3.6


def test_the_whole_train_clears_a_restriction_before_speeding_up():
    line = flat_line(20_000.0, limits=[(0.0, 300.0), (5_000.0, 100.0), (8_000.0, 300.0)])
    train = simple_train()
    traj = minimum_time_run(Simulator(line, train), 0.0, 19_000.0).trajectory
    inside = (traj.position_m >= 5_000.0) & (traj.position_m < 8_000.0 + train.length_m)
    assert np.all(traj.speed_mps[inside] <= 100 / 3.6 + 1e-9)
    assert np.max(traj.speed_mps[traj.position_m > 12_000]) > 250 / 3.6


def test_timetable_driving_runs_in_the_scheduled_time_and_saves_energy(bundled):
    sim = bundled["sim"]
    s0, s1 = bundled["origin_m"], bundled["destination_m"]
    scheduled = bundled["journey"].scheduled_running_time_s
    run = timetable_run(sim, s0, s1, scheduled)
    assert run.trajectory.running_time_s == pytest.approx(scheduled, abs=0.5)
    assert run.trajectory.max_overspeed_mps <= 0.0
    assert run.trajectory.net_energy_j < run.minimum_time.trajectory.net_energy_j


def test_the_default_journey_has_a_timetable_margin(bundled):
    fastest = minimum_time_run(bundled["sim"], bundled["origin_m"], bundled["destination_m"])
    margin = bundled["journey"].scheduled_running_time_s / fastest.running_time_s - 1
    assert 0.05 <= margin <= 0.12


def test_impossible_running_time_is_refused(bundled):
    with pytest.raises(InputError, match="below the minimum running time"):
        timetable_run(bundled["sim"], bundled["origin_m"], bundled["destination_m"], 600.0)
    with pytest.raises(InputError, match="need 0 <= origin < destination"):
        minimum_time_run(bundled["sim"], 100_000.0, 50_000.0)

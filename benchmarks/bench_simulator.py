"""Simulator benchmark: the whole bundled line, stop to stop (137.5 km), one trajectory and a
batch of 64 commands, against the hardware floor measured beside it. Prints one JSON object.

The commands are perturbations (sigma 0.1) of the timetable driving's per-segment command, so every
run covers the whole line, as the optimiser's draws do. ``trajectory_ms_median`` is the batch time
divided by 64, on one core (numba threads = 1); ``trajectory_ms_median_all_cores`` uses every core.

The floor (``floor_ms_median``) is a bare numba RK4 of the same number of steps as the engine took
per trajectory (events included): Davis resistance, a gradient lookup on a 1 m grid, capped
traction and the electric energy, nothing else. ``floor_ratio`` = trajectory / floor, measured in
the same run (the engine and the floor take turns, repeat by repeat; the ratio is the median of
the per-repeat ratios), for the nominal train and for the same train with every effect beyond the paper
active (``*_all_effects``).

``compile`` is the compilation of every variant the project uses from an empty cache
(``scripts/warm_up.py`` in a fresh process with ``NUMBA_CACHE_DIR`` an empty folder): seconds and
functions compiled per variant, the total against the 3-minute target, and the peak resident
memory of that process (``--no-compile`` skips it).

    .venv/bin/python benchmarks/bench_simulator.py [--repeats 15] [--no-compile]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numba
import numpy as np
from numba import njit

from train_advisory.io import resources as bundled
from train_advisory.io.config_files import load_line, load_train
from train_advisory.model.command import SegmentCommand
from train_advisory.planning.minimum_time import minimum_time_run
from train_advisory.planning.timetable import timetable_run
from train_advisory.sim.simulator import Simulator

SEGMENT_M = 200.0
WARM_UP = Path(__file__).resolve().parents[1] / "scripts" / "warm_up.py"
COMPILE_TARGET_S = 180.0


@njit(cache=True, error_model="numpy", nogil=True, inline="always")
def _floor_rhs(s, v, u, grid_sin, m_eff, mass, a, b, c, f_max, p_max, aux):
    """(ds/dt, dv/dt, dE/dt): Davis, the gradient on a 1 m grid (linear between points), traction
    min(F, P/v), the power drawn through an efficiency linear in power."""
    i = int(s)
    n = grid_sin.shape[0]
    if i < 0:
        i = 0
    if i >= n - 1:
        i = n - 2
    f = s - i
    sin_slope = (1.0 - f) * grid_sin[i] + f * grid_sin[i + 1]
    speed = v if v > 0.0 else 0.0
    cap = f_max if speed * f_max <= p_max else p_max / speed
    traction = u * cap if u > 0.0 else 0.0
    resist = a + b * speed + c * speed * speed
    p_mech = traction * speed
    eta = 8.6e-9 * p_mech + 0.8
    return speed, (traction - resist - mass * 9.80665 * sin_slope) / m_eff, p_mech / eta + aux


@njit(cache=True, error_model="numpy", nogil=True)
def floor_run(n_steps, dt, s0, u, grid_sin, m_eff, mass, a, b, c, f_max, p_max, aux):
    """The bare RK4: state (s, v, E) in local variables, ``n_steps`` steps of ``dt`` with a
    constant command; the fastest plain way to write it in numba."""
    s, v, e = s0, 0.0, 0.0
    for _ in range(n_steps):
        k1s, k1v, k1e = _floor_rhs(s, v, u, grid_sin, m_eff, mass, a, b, c, f_max, p_max, aux)
        k2s, k2v, k2e = _floor_rhs(s + 0.5 * dt * k1s, v + 0.5 * dt * k1v, u, grid_sin, m_eff, mass, a, b, c,
                                   f_max, p_max, aux)
        k3s, k3v, k3e = _floor_rhs(s + 0.5 * dt * k2s, v + 0.5 * dt * k2v, u, grid_sin, m_eff, mass, a, b, c,
                                   f_max, p_max, aux)
        k4s, k4v, k4e = _floor_rhs(s + dt * k3s, v + dt * k3v, u, grid_sin, m_eff, mass, a, b, c, f_max, p_max, aux)
        s += dt / 6.0 * (k1s + 2.0 * (k2s + k3s) + k4s)
        v += dt / 6.0 * (k1v + 2.0 * (k2v + k3v) + k4v)
        e += dt / 6.0 * (k1e + 2.0 * (k2e + k3e) + k4e)
    return s, v, e


def all_effects(train):
    """The train with every effect beyond the paper active (small, non-neutral values)."""
    return train.with_effects(tunnel_extra_c_n_per_mps2=2.0, wind_offset_mps=1.0, aux_per_traction_power=0.01,
                              regen_max_power_w=6e6, adhesion_max_force_n=0.98 * train.traction.max_force_n,
                              traction_efficiency_per_mps=1e-4)


def per_segment_command(traj, start_m, end_m) -> np.ndarray:
    n = SegmentCommand.n_segments(start_m, end_m, SEGMENT_M)
    idx = np.clip(((traj.position_m - start_m) // SEGMENT_M).astype(int), 0, n - 1)
    sums = np.bincount(idx, weights=traj.u, minlength=n)
    counts = np.maximum(np.bincount(idx, minlength=n), 1)
    return sums / counts


def compile_from_nothing() -> dict:
    """Every variant compiled in a fresh process on an empty cache (the set-up's compile step)."""
    with tempfile.TemporaryDirectory(prefix="numba-cache-") as cache:
        t0 = time.perf_counter()
        done = subprocess.run([sys.executable, str(WARM_UP), "--json"], env={**os.environ, "NUMBA_CACHE_DIR": cache},
                              capture_output=True, text=True, check=True)
        wall_s = time.perf_counter() - t0
    peak_kb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    report = json.loads(done.stdout)
    return {"wall_s": round(wall_s, 1), "target_s": COMPILE_TARGET_S, "meets_target": wall_s <= COMPILE_TARGET_S,
            "compiled_functions": report["compiled_functions"], "peak_rss_mb": round(peak_kb / 1024, 1),
            "variants": report["variants"]}


def interleaved(fns: dict, repeats: int) -> dict[str, list[float]]:
    """Each function timed ``repeats`` times (ms), the functions taking turns."""
    times = {name: [] for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            times[name].append((time.perf_counter() - t0) * 1e3)
    return times


def median_ms(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--no-compile", action="store_true", help="skip the compilation from an empty cache")
    args = ap.parse_args()
    compiled = None if args.no_compile else compile_from_nothing()   # first: the machine is quiet

    line = load_line(bundled.line_path("lgv_rhin_rhone_est"))
    train = load_train(bundled.train_path("tgv_dasye"))
    sim = Simulator(line, train)
    s0, s1 = 0.0, line.length_m
    t_min = minimum_time_run(sim, s0, s1).running_time_s
    base = timetable_run(sim, s0, s1, 1.08 * t_min)
    u0 = per_segment_command(base.trajectory, s0, s1)
    rng = np.random.default_rng(0)
    u = np.clip(u0 + rng.normal(0.0, 0.1, size=(args.batch, len(u0))), -1, 1)
    t_limit = 1.3 * t_min

    cmd = SegmentCommand(s0, SEGMENT_M, u[0])
    sim.run(cmd, s0, time_limit_s=t_limit)  # compile / load cache
    single_ms = median_ms(lambda: sim.run(cmd, s0, time_limit_s=t_limit), args.repeats)
    traj = sim.run(cmd, s0, time_limit_s=t_limit)

    def batch():
        return sim.run_batch(u, segment_start_m=s0, segment_length_m=SEGMENT_M, start_m=s0, time_limit_s=t_limit)

    all_threads = numba.get_num_threads()
    numba.set_num_threads(1)
    res = batch()
    steps = int(np.median(res.steps))

    # the floor, same step count, same core
    grid = np.arange(0.0, line.length_m + 2.0)
    grid_sin = sim.profile.terms(grid).sin_slope
    p = sim.params
    floor_args = (steps, sim.dt_s, s0, 0.6, grid_sin, p.mass_kg * p.rotating_mass_factor, p.mass_kg, p.davis_a_n,
                  p.davis_b_n_per_mps, p.davis_c_n_per_mps2, p.traction_max_force_n, p.traction_max_power_w,
                  p.aux_power_w)
    floor_run(*floor_args)

    fx_sim = sim.with_train(all_effects(train))
    assert fx_sim.effects is not None

    def batch_fx():
        return fx_sim.run_batch(u, segment_start_m=s0, segment_length_m=SEGMENT_M, start_m=s0, time_limit_s=t_limit)

    res_fx = batch_fx()
    steps_fx = int(np.median(res_fx.steps))
    floor_args_fx = (steps_fx, *floor_args[1:])
    # engine and floor alternately, repeat by repeat: a change of the machine's speed (it varies by
    # 30 % from run to run here) falls on both sides of each ratio
    times = interleaved({
        "engine": batch,
        "floor": lambda: [floor_run(*floor_args) for _ in range(args.batch)],
        "engine_fx": batch_fx,
        "floor_fx": lambda: [floor_run(*floor_args_fx) for _ in range(args.batch)],
    }, args.repeats)
    one_core_ms, fx_ms = statistics.median(times["engine"]), statistics.median(times["engine_fx"])
    floor_ms = statistics.median(times["floor"]) / args.batch
    floor_fx_ms = statistics.median(times["floor_fx"]) / args.batch
    ratio = statistics.median(e / f for e, f in zip(times["engine"], times["floor"]))
    ratio_fx = statistics.median(e / f for e, f in zip(times["engine_fx"], times["floor_fx"]))

    numba.set_num_threads(all_threads)
    batch()
    all_cores_ms = median_ms(batch, args.repeats)
    traj_ms = one_core_ms / args.batch
    fx_traj_ms = fx_ms / args.batch

    print(json.dumps({
        "benchmark": "simulator_whole_line",
        "line_length_m": line.length_m,
        "segments": len(u0),
        "track_cells": sim.profile.n_cells,
        "batch_size": args.batch,
        "dt_s": sim.dt_s,
        "fixed_steps_per_trajectory": int(round(float(np.median(res.arrival_time_s)) / sim.dt_s)),
        "steps_per_trajectory": steps,
        "single_ms_median": round(single_ms, 4),
        "trajectory_ms_median": round(traj_ms, 4),
        "trajectory_ms_median_all_cores": round(all_cores_ms / args.batch, 4),
        "floor_ms_median": round(floor_ms, 4),
        "floor_ratio": round(ratio, 3),
        "ns_per_step": round(1e6 * traj_ms / steps, 1),
        "floor_ns_per_step": round(1e6 * floor_ms / steps, 1),
        "trajectory_ms_median_all_effects": round(fx_traj_ms, 4),
        "floor_ms_median_all_effects": round(floor_fx_ms, 4),
        "floor_ratio_all_effects": round(ratio_fx, 3),
        "ns_per_step_all_effects": round(1e6 * fx_traj_ms / steps_fx, 1),
        "target_floor_ratio": 1.5,
        "target_floor_ratio_all_effects": 2.0,
        "meets_targets": ratio <= 1.5 and ratio_fx <= 2.0,
        "cores": all_threads,
        "stopped_runs": int(np.sum(res.status == 0)),
        "single_run_status": traj.status,
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
        "python": platform.python_version(),
        "numba": numba.__version__,
        "compile": compiled,
    }, indent=2))


if __name__ == "__main__":
    main()

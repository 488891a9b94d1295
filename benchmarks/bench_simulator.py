"""Simulator benchmark: the whole bundled line, stop to stop (137.5 km), one trajectory and a
batch of 64 commands. Prints one JSON object.

The commands are perturbations (sigma 0.1) of the timetable driving's per-segment command, so every
run covers the whole line, as the optimiser's draws do. ``trajectory_ms_median`` is the batch time
divided by 64, on one core (numba threads = 1); ``trajectory_ms_median_all_cores`` uses every core.

    .venv/bin/python benchmarks/bench_simulator.py [--repeats 15]
"""

from __future__ import annotations

import argparse
import json
import platform
import resource
import statistics
import time

import numba
import numpy as np

from train_advisory.io import resources as bundled
from train_advisory.io.config_files import load_line, load_train
from train_advisory.planning.minimum_time import minimum_time_run
from train_advisory.planning.timetable import timetable_run
from train_advisory.sim.simulator import SegmentCommand, Simulator

SEGMENT_M = 200.0


def per_segment_command(traj, start_m, end_m) -> np.ndarray:
    n = SegmentCommand.n_segments(start_m, end_m, SEGMENT_M)
    idx = np.clip(((traj.position_m - start_m) // SEGMENT_M).astype(int), 0, n - 1)
    sums = np.bincount(idx, weights=traj.u, minlength=n)
    counts = np.maximum(np.bincount(idx, minlength=n), 1)
    return sums / counts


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
    args = ap.parse_args()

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
    batch()
    one_core_ms = median_ms(batch, args.repeats)
    numba.set_num_threads(all_threads)
    batch()
    all_cores_ms = median_ms(batch, args.repeats)
    res = batch()

    print(json.dumps({
        "benchmark": "simulator_whole_line",
        "line_length_m": line.length_m,
        "segments": len(u0),
        "batch_size": args.batch,
        "dt_s": sim.dt_s,
        "steps_per_trajectory": int(round(float(np.median(res.arrival_time_s)) / sim.dt_s)),
        "single_ms_median": round(single_ms, 4),
        "trajectory_ms_median": round(one_core_ms / args.batch, 4),
        "trajectory_ms_median_all_cores": round(all_cores_ms / args.batch, 4),
        "cores": all_threads,
        "target_trajectory_ms": 0.5,
        "meets_target": one_core_ms / args.batch <= 0.5,
        "stopped_runs": int(np.sum(res.status == 0)),
        "single_run_status": traj.status,
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
        "python": platform.python_version(),
        "numba": numba.__version__,
    }, indent=2))


if __name__ == "__main__":
    main()

"""Optimiser benchmark: CMA-ES plans for the default journey and the whole line, the gap to the
independent DP reference (``planning/gap.py``: its one definition, the reference's error estimate
by refinement and the engine's run of its command) — ``gap_pct`` against the reference under the
plan's driveability rule, ``gap_free_pct`` against the free one —, the saving over the baseline driving,
replanning latency on the second half of the default journey, and the executors compared on one
population. Prints one JSON object.

    .venv/bin/python benchmarks/bench_optimizer.py [--quick]

``--quick`` skips the whole-line reference and uses fewer replans.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import time

import numpy as np

from train_advisory.io import resources as bundled
from train_advisory.io.config_files import load_line, load_train
from train_advisory.io.journey_file import load_journey
from train_advisory.onboard.replan import replan
from train_advisory.planning.executors import KernelThreads, ProcessPool
from train_advisory.planning.gap import certify_references
from train_advisory.planning.minimum_time import minimum_time_run
from train_advisory.planning.optimizer import OptimizerSettings, optimize
from train_advisory.planning.plan import Plan
from train_advisory.planning.problem import JourneyProblem
from train_advisory.planning.reference import GRIDS
from train_advisory.planning.timetable import timetable_run
from train_advisory.sim.simulator import Simulator
from train_advisory.units import J_PER_KWH

REFERENCE_GRID = GRIDS["fine"]


def plan_case(sim, origin, destination, running_time, settings, reference: bool) -> dict:
    problem = JourneyProblem(sim, origin, destination, running_time)
    result = optimize(problem, settings)
    base = timetable_run(sim, origin, destination, running_time).trajectory.net_energy_j / J_PER_KWH
    out = {
        "optimize_wall_s": round(result.wall_s, 3), "evaluations": result.evaluations,
        "segments": problem.n_segments, "running_time_s": round(running_time, 1),
        "energy_kwh": round(result.energy_kwh, 2), "start_energy_kwh": round(result.start_energy_kwh, 2),
        "baseline_energy_kwh": round(base, 2), "saving_pct": round(100 * (1 - result.energy_kwh / base), 2),
        "feasible": result.residuals.feasible,
    }
    if result.driveability is not None:   # issue #11: driveability and what it costs
        d = result.driveability
        out.update(driveable=d.meets_rule, n_phases=len(d.phases), changes_per_min=round(d.changes_per_min, 3),
                   short_phase_share=round(d.short_share, 3),
                   free_energy_kwh=None if result.free_energy_kwh is None else round(result.free_energy_kwh, 2),
                   driveability_cost_pct=None if result.driveability_cost_pct is None
                   else round(result.driveability_cost_pct, 3))
    if reference:
        # gap_pct: against the reference under the plan's rule; gap_free_pct: against the free one
        t0 = time.perf_counter()
        refs = certify_references(problem, REFERENCE_GRID, settings.driveability)
        out.update(refs.figures(result.trajectory.net_energy_j),
                   references_wall_s=round(time.perf_counter() - t0, 1),
                   arrival_time_error_s=round(result.residuals.arrival_time_error_s, 2))
    return out, problem, result


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    settings = OptimizerSettings.load(bundled.config_dir() / "optimizer.yaml")
    journey = load_journey(bundled.journey_path())
    line = load_line(bundled.line_path(journey.line_id))
    sim = Simulator(line, load_train(bundled.train_path(journey.train_id)))
    route = journey.route(line)
    origin, destination = route.origin_m, route.destination_m
    optimize(JourneyProblem(sim, origin, origin + 20_000, 400.0), settings)  # compile / load caches

    default, problem, result = plan_case(sim, origin, destination, journey.scheduled_running_time_s, settings, True)
    t_whole = 1.08 * minimum_time_run(sim, 0.0, line.length_m).running_time_s
    whole, _, _ = plan_case(sim, 0.0, line.length_m, t_whole, settings, not args.quick)

    # replanning on the second half: on-plan states, and states 2 % slow and 3 s late
    plan = Plan.from_command(problem, result.u, result.trajectory)
    traj = result.trajectory
    half = 0.5 * (origin + destination)
    walls, statuses = [], []
    positions = np.linspace(half, destination - 3_000.0, 5 if args.quick else 12)
    for speed_factor, delay_s in ((1.0, 0.0), (0.98, 3.0)):
        for s in positions:
            i = int(np.searchsorted(traj.position_m, s))
            state = JourneyProblem(sim, traj.position_m[i], destination, journey.scheduled_running_time_s,
                                   start_speed_mps=traj.speed_mps[i] * speed_factor, start_time_s=traj.t_s[i] + delay_s,
                                   segment_origin_m=problem.segment_origin_m)
            res = replan(state, plan, budget_s=1.0)
            walls.append(res.wall_s)
            statuses.append(res.status)

    # executors on one population of the default journey
    rng = np.random.default_rng(0)
    pop = np.clip(result.u + rng.normal(0, 0.05, size=(24, len(result.u))), -1, 1)
    timings = {}
    for name, executor in (("threads", KernelThreads()), ("processes", ProcessPool())):
        executor.evaluate(problem, pop)
        samples = []
        for _ in range(7):
            t0 = time.perf_counter()
            executor.evaluate(problem, pop)
            samples.append(time.perf_counter() - t0)
        executor.close()
        timings[name] = round(statistics.median(samples) * 1e3, 2)

    print(json.dumps({
        "benchmark": "optimizer",
        "default_journey": default,
        "whole_line": whole,
        "replan_second_half": {"replan_wall_s_p50": round(float(np.percentile(walls, 50)), 3),
                               "replan_wall_s_p95": round(float(np.percentile(walls, 95)), 3),
                               "replans": len(walls), "ok": statuses.count("ok"), "budget_s": 1.0},
        "population_24_ms_median": timings,
        "targets": {"whole_line_optimize_wall_s": 10.0, "replan_wall_s_p95": 1.0, "gap_pct": 0.5},
        "settings": {"phases": [dataclasses.asdict(p) for p in settings.phases], "popsize": settings.popsize},
    }, indent=2))


if __name__ == "__main__":
    main()

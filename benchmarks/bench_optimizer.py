"""Optimiser benchmark: driveable CMA-ES plans on five journeys of three kinds, each
with three seeds, their gap to the independent DP reference (``planning/gap.py``: its one
definition, the reference's error estimate by refinement and the engine's run of its command), the
seed spread (also with the train calibrated on the bundled measured runs), driveability and what
it costs, the saving over the baseline driving, replanning latency on the second half of the
default journey, and the executors compared on one population. Prints one JSON object, and the
table of docs/performance.md (markdown) on standard error.

    .venv/bin/python benchmarks/bench_optimizer.py [--quick] [--seeds 1,2,3] [--cases a,b]

Beside them (``analytic``, not with ``--quick``): the closed-form optimum on a straight 60 km line,
flat and rising 3 per mille (``planning/analytic_optimum.py``), each seed's plan and the free reference
against it. The journeys (``cases``): the bundled high-speed line (the default journey, 79 km, and the whole
line, 137.5 km, at 1.08 x its minimum running time; the default journey on the line with the
zones of a real one, ``ZONES``, at 1.08 x its minimum running time) and three TTOBench journeys (vendored under
``config/ttobench``): a metro leg (Beijing Subway, Songjiazhuang - Yizhuang, one station to the
next), a regional run (Stadler FLIRT, St. Gallen - Wil, 29.6 km non-stop) and an urban through
run (FLIRT, Zurich Stadelhofen - Altstetten, 5.8 km non-stop), each at 1.12 x its minimum
running time. ``--quick`` skips the whole line and the calibrated train, and uses fewer replans.
Wall times are single runs on whatever the machine is doing: quote them with its load.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics
import sys
import time
from dataclasses import dataclass

import numpy as np

from train_advisory.calibration.report import calibrate_runs, calibrated_train
from train_advisory.io import resources as bundled
from train_advisory.io.config_files import load_line, load_train
from train_advisory.io.journey_file import load_journey
from train_advisory.io.measured_run import read_runs
from train_advisory.io.ttobench import load_ttobench_track, load_ttobench_train
from train_advisory.model.zones import LineZones, LowAdhesion, PowerLimit, Span
from train_advisory.onboard.replan import replan
from train_advisory.onboard.session_types import SessionSettings
from train_advisory.planning.analytic_optimum import AnalyticOptimum, analytic_train, straight_line
from train_advisory.planning.drive_rule import DriveabilityRule
from train_advisory.planning.executors import KernelThreads, ProcessPool
from train_advisory.planning.gap import certify_references, gap_pct
from train_advisory.planning.minimum_time import minimum_time_run
from train_advisory.planning.optimizer import OptimizerSettings, optimize
from train_advisory.planning.phases import assess, phases_of
from train_advisory.planning.plan import Plan
from train_advisory.planning.problem import JourneyProblem
from train_advisory.planning.reference import GRIDS, solve_reference
from train_advisory.planning.timetable import timetable_run
from train_advisory.sim.simulator import Simulator
from train_advisory.units import J_PER_KWH, kwh_to_j

TTO = bundled.config_dir() / "ttobench"
# the constraints of a real line on the bundled one (model/zones.py): the case "zoned_line"
ZONES = LineZones(neutral_sections=(Span(70_000.0, 70_400.0), Span(110_000.0, 110_400.0)),
                  regeneration_off=(Span(125_000.0, 131_000.0),), power_limits=(PowerLimit(90_000.0, 95_000.0, 8e6),),
                  low_adhesion=(LowAdhesion(100_000.0, 102_000.0, 0.08),))
REPLAN_BUDGET_S = SessionSettings().replan_budget_s   # the replanner node's default budget
TARGETS = {"gap_pct": 0.5, "seed_spread_pct": 0.3, "whole_line_optimize_wall_s": 5.0, "replan_wall_s_p95": 0.5}


@dataclass(frozen=True)
class Case:
    name: str
    kind: str            # high-speed, metro, regional, urban
    sim: Simulator
    origin_m: float
    destination_m: float
    running_time_s: float
    note: str
    segment_length_m: float = 200.0   # the plan's segments: shorter on the short journeys


def _tto(track: str, train: str) -> Simulator:
    return Simulator(load_ttobench_track(TTO / "tracks" / f"{track}.json"),
                     load_ttobench_train(TTO / "trains" / f"{train}.json"))


def _margin(sim: Simulator, a: float, b: float, factor: float) -> float:
    return round(factor * minimum_time_run(sim, a, b).running_time_s, 1)


def cases(names: set[str] | None) -> list[Case]:
    journey = load_journey(bundled.journey_path())
    line = load_line(bundled.line_path(journey.line_id))
    sim = Simulator(line, load_train(bundled.train_path(journey.train_id)))
    route = journey.route(line)
    out = [Case("default_journey", "high-speed", sim, route.origin_m, route.destination_m,
                journey.scheduled_running_time_s, f"{journey.journey_id}, its timetable"),
           Case("whole_line", "high-speed", sim, 0.0, line.length_m, _margin(sim, 0.0, line.length_m, 1.08),
                "the bundled line end to end, 1.08 x minimum time")]
    zoned = Simulator(dataclasses.replace(line, zones=ZONES), sim.train)
    out.append(Case("zoned_line", "high-speed", zoned, route.origin_m, route.destination_m,
                    _margin(zoned, route.origin_m, route.destination_m, 1.08),
                    "the default journey with two neutral sections, a regeneration-off zone, a power limit "
                    "and a low-adhesion stretch, 1.08 x minimum time"))
    metro = _tto("CN_Songjiazhuang_Yizhuang", "CN_Beijing_Subway")
    out.append(Case("ttobench_metro", "metro", metro, 3906.0, 6272.0, _margin(metro, 3906.0, 6272.0, 1.12),
                    "Beijing Subway, stop 3 to stop 4 (3906-6272 m), 1.12 x minimum time, 50 m segments", 50.0))
    regional = _tto("CH_StGallen_Wil", "CH_Stadler_FLIRT_TPF")
    out.append(Case("ttobench_regional", "regional", regional, 0.0, 29556.1,
                    _margin(regional, 0.0, 29556.1, 1.12), "FLIRT, St. Gallen - Wil non-stop, 1.12 x minimum time"))
    urban = _tto("CH_Stadelhofen_Altstetten", "CH_Stadler_FLIRT_TPF")
    out.append(Case("ttobench_urban", "urban", urban, 0.0, 5790.0, _margin(urban, 0.0, 5790.0, 1.12),
                    "FLIRT, Zurich Stadelhofen - Altstetten non-stop, 1.12 x minimum time, 100 m segments", 100.0))
    return [c for c in out if names is None or c.name in names]


def one_plan(problem: JourneyProblem, settings: OptimizerSettings) -> tuple[dict, object]:
    result = optimize(problem, settings)
    out = {"seed": settings.seed, "energy_kwh": round(result.energy_kwh, 3),
           "optimize_wall_s": round(result.wall_s, 2), "evaluations": result.evaluations,
           "feasible": bool(result.residuals.feasible), "stop_reason": result.stop_reason}
    d = result.driveability
    if d is not None:   # driveability and what it costs
        out.update(driveable=bool(d.meets_rule), n_phases=len(d.phases), changes_per_min=round(d.changes_per_min, 3),
                   short_phase_share=round(d.short_share, 3),
                   free_energy_kwh=None if result.free_energy_kwh is None else round(result.free_energy_kwh, 3),
                   driveability_cost_pct=None if result.driveability_cost_pct is None
                   else round(result.driveability_cost_pct, 3))
    return out, result


def spread_pct(results: list) -> float:
    """The seeds' spread: the most expensive plan's net energy above the cheapest's, in % of the
    energy the cheapest draws (the gap's scale, ``planning/gap.py``: a net energy can be negative
    on a descent)."""
    net = [r.trajectory.net_energy_j for r in results]
    cheapest = results[int(np.argmin(net))].trajectory
    return 100.0 * (max(net) - min(net)) / cheapest.consumed_total_j


def plan_case(case: Case, settings: OptimizerSettings, seeds: list[int], reference_grid) -> tuple[dict, list]:
    problem = JourneyProblem(case.sim, case.origin_m, case.destination_m, case.running_time_s,
                             segment_length_m=case.segment_length_m)
    runs, results = [], []
    for seed in seeds:
        out, result = one_plan(problem, dataclasses.replace(settings, seed=seed))
        runs.append(out)
        results.append(result)
    base = timetable_run(case.sim, case.origin_m, case.destination_m, case.running_time_s).trajectory
    base_kwh = base.net_energy_j / J_PER_KWH
    energies = [r["energy_kwh"] for r in runs]
    summary = {
        "kind": case.kind, "journey": case.note, "length_km": round((case.destination_m - case.origin_m) / 1e3, 2),
        "segments": problem.n_segments, "running_time_s": case.running_time_s,
        "energy_kwh_median": round(statistics.median(energies), 3),
        "seed_spread_pct": round(spread_pct(results), 3),
        "drawn_energy_kwh_median": round(statistics.median(r.trajectory.consumed_total_j for r in results)
                                         / J_PER_KWH, 3),
        "optimize_wall_s_median": round(statistics.median(r["optimize_wall_s"] for r in runs), 2),
        "driveable_seeds": sum(bool(r.get("driveable")) for r in runs),
        "baseline_energy_kwh": round(base_kwh, 3),
        "saving_pct_median": round(100 * (1 - statistics.median(energies) / base_kwh), 2),
        "seeds": runs,
    }
    # the paper's method beside it: CMA-ES on the free segment command (the configured stages, no
    # driveability rule), one seed; the best unconstrained command found is the cheaper of its
    # command and the free reference's (re-simulated by the engine, below)
    free = optimize(problem, dataclasses.replace(settings, driveability=None, seed=seeds[0]))
    fd = phases_of(problem, free.u, free.trajectory)
    free_check = assess(fd, settings.driveability or DriveabilityRule())
    summary["free_cma_es"] = {"energy_kwh": round(free.energy_kwh, 3), "optimize_wall_s": round(free.wall_s, 2),
                              "feasible": bool(free.residuals.feasible), "n_phases": len(fd),
                              "changes_per_min": round(free_check.changes_per_min, 3),
                              "short_phase_share": round(free_check.short_share, 3),
                              "driveable": bool(free_check.meets_rule)}
    best_free_kwh = free.energy_kwh if free.residuals.feasible else np.inf
    if reference_grid is not None:
        # gap_pct: against the reference under the plan's rule; gap_free_pct: against the free one
        t0 = time.perf_counter()
        try:
            refs = certify_references(problem, reference_grid, settings.driveability)
        except ValueError as exc:    # the DP found no run meeting the rule: the free reference alone
            summary["reference_under_rule"] = str(exc)
            refs = certify_references(problem, reference_grid, None)
        median_seed = results[int(np.argsort(energies)[len(energies) // 2])]
        summary.update(refs.figures(median_seed.trajectory.net_energy_j),
                       references_wall_s=round(time.perf_counter() - t0, 1),
                       gap_pct_seeds=[round(gap_pct(r.trajectory.net_energy_j, refs.for_gap), 3) for r in results],
                       free_cma_es_gap_free_pct=round(gap_pct(kwh_to_j(free.energy_kwh), refs.free), 3))
        if refs.under_rule is None:     # no reference under the rule: the gaps above are the free ones
            summary["gap_free_pct"], summary["gap_pct"] = summary.pop("gap_pct"), None
            summary["gap_free_pct_seeds"], summary["gap_pct_seeds"] = summary.pop("gap_pct_seeds"), None
        if refs.free.engine_residuals.feasible:
            best_free_kwh = min(best_free_kwh, refs.free.engine_energy_j / J_PER_KWH)
    if np.isfinite(best_free_kwh):
        # what driveability costs: the plan (median seed) above the best unconstrained command found
        summary["best_free_energy_kwh"] = round(best_free_kwh, 3)
        summary["driveability_cost_pct"] = round(100 * (statistics.median(energies) - best_free_kwh)
                                                 / summary["drawn_energy_kwh_median"], 3)
    return summary, results


ANALYTIC_LENGTH_M, ANALYTIC_HOLD_MPS, ANALYTIC_ETA = 60_000.0, 40.0, 0.85


def analytic(settings: OptimizerSettings, seeds: list[int], grid) -> dict:
    """The closed-form optimum (``planning/analytic_optimum.py``) on a straight 60 km line, flat and
    rising 3 per mille, the bundled train with a constant efficiency (0.85), nothing recovered, no
    auxiliaries, at the optimum's running time holding 40 m/s: each seed's plan and the reference
    (free, on ``grid``) against the optimum for their own running times, and the plans' phases."""
    train = analytic_train(load_train(bundled.train_path("tgv_dasye")), ANALYTIC_ETA)
    out = {}
    for name, gradient in (("flat", 0.0), ("rising_3_permil", 3e-3)):
        sim = Simulator(straight_line(ANALYTIC_LENGTH_M + 1000.0, gradient, 200.0 / 3.6), train)
        opt = AnalyticOptimum(train, ANALYTIC_LENGTH_M, ANALYTIC_ETA, gradient)
        scheduled = round(opt.run(ANALYTIC_HOLD_MPS).running_time_s, 1)
        problem = JourneyProblem(sim, 0.0, ANALYTIC_LENGTH_M, scheduled)
        bracket = (ANALYTIC_HOLD_MPS - 5.0, ANALYTIC_HOLD_MPS + 5.0)
        best = opt.for_time(scheduled, bracket)
        plans = []
        for seed in seeds:
            result = optimize(problem, dataclasses.replace(settings, seed=seed))
            plan = Plan.from_command(problem, result.u, result.trajectory)
            at = opt.for_time(plan.running_time_s, bracket)
            plans.append({"seed": seed, "gap_pct": round(100 * (plan.energy_j / at.energy_j - 1), 3),
                          "phases": [p.kind for p in plan.command_phases], "optimize_wall_s": round(result.wall_s, 2)})
        t0 = time.perf_counter()
        ref = solve_reference(problem, grid)
        at = opt.for_time(ref.running_time_s, bracket)
        out[name] = {"running_time_s": scheduled, "optimum_energy_kwh": round(best.energy_j / J_PER_KWH, 3),
                     "holding_speed_mps": round(best.holding_speed_mps, 3),
                     "braking_speed_mps": round(best.braking_speed_mps, 3),
                     "phase_lengths_m": [round(x) for x in best.phase_lengths_m],
                     "plan_gap_pct_median": statistics.median(p["gap_pct"] for p in plans),
                     "plans_with_its_phases": sum(p["phases"] == ["power", "hold", "coast", "brake"] for p in plans),
                     "reference_gap_pct": round(100 * (ref.energy_j / at.energy_j - 1), 3),
                     "reference_wall_s": round(time.perf_counter() - t0, 1), "seeds": plans}
    return out


def calibrated(quick: bool):
    """The train calibrated on the bundled identification runs (what ``train-advisory calibrate``
    writes as calibrated_train.yaml), or None with ``--quick``."""
    if quick:
        return None
    sets = bundled.bundled_runs()
    report = calibrate_runs(read_runs(sets[0]).runs, read_runs(sets[1]).runs,
                            load_train(bundled.train_path("tgv_dasye")))
    return calibrated_train(report)


def replan_latency(case: Case, result, quick: bool) -> dict:
    """Replans on the second half of the journey from on-plan states and from states 2 % slow and 3 s late."""
    problem = JourneyProblem(case.sim, case.origin_m, case.destination_m, case.running_time_s,
                             segment_length_m=case.segment_length_m)
    plan = Plan.from_command(problem, result.u, result.trajectory)
    traj = result.trajectory
    half = 0.5 * (case.origin_m + case.destination_m)
    walls, statuses = [], []
    for speed_factor, delay_s in ((1.0, 0.0), (0.98, 3.0)):
        for s in np.linspace(half, case.destination_m - 3_000.0, 5 if quick else 12):
            i = int(np.searchsorted(traj.position_m, s))
            state = JourneyProblem(case.sim, traj.position_m[i], case.destination_m, case.running_time_s,
                                   start_speed_mps=traj.speed_mps[i] * speed_factor, start_time_s=traj.t_s[i] + delay_s,
                                   segment_length_m=case.segment_length_m, segment_origin_m=problem.segment_origin_m)
            res = replan(state, plan, budget_s=REPLAN_BUDGET_S)
            walls.append(res.wall_s)
            statuses.append(res.status)
    return {"replan_wall_s_p50": round(float(np.percentile(walls, 50)), 3),
            "replan_wall_s_p95": round(float(np.percentile(walls, 95)), 3),
            "replans": len(walls), "ok": statuses.count("ok"), "budget_s": REPLAN_BUDGET_S}


def executors(case: Case, result) -> dict:
    problem = JourneyProblem(case.sim, case.origin_m, case.destination_m, case.running_time_s,
                             segment_length_m=case.segment_length_m)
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
    return timings


def table(out: dict) -> str:
    """The benchmark's figures as a markdown table (the one docs/performance.md shows): a row per journey."""
    head = ("| journey | plan, median (kWh) | drawn (kWh) | reference under the rule ± estimate (kWh) "
            "| its run: own / engine (kWh) | engine agreement | correction to the schedule (kWh) "
            "| **gap** (of drawn) | seed spread (of drawn) | driveable | plan wall, median |")
    rows = [head, "|" + " --- |" * (head.count("|") - 1)]
    for name, c in out.items():
        if not isinstance(c, dict) or "energy_kwh_median" not in c:
            continue
        ref = c.get("reference_energy_kwh")
        ref_cell = "" if ref is None else f"{ref:.3f} ± {c['reference_error_kwh']:.3f}"
        run_cell = "" if ref is None else \
            f"{c['reference_run_energy_kwh']:.3f} / {c['reference_engine_energy_kwh']:.3f}"
        gap = c.get("gap_pct")
        rows.append(
            f"| {name} | {c['energy_kwh_median']:.3f} | {c['drawn_energy_kwh_median']:.3f} | {ref_cell} | {run_cell} "
            f"| {'' if ref is None else format(c['reference_engine_agreement_pct'], '.4f') + ' %'} "
            f"| {'' if ref is None else format(c['reference_schedule_correction_kwh'], '.3f')} "
            f"| {'' if gap is None else format(gap, '.2f') + ' ± ' + format(c['gap_error_pct'], '.2f') + ' %'} "
            f"| {c['seed_spread_pct']:.2f} % | {c['driveable_seeds']} of {len(c['seeds'])} "
            f"| {c['optimize_wall_s_median']:.1f} s |")
    for name, a in out.get("analytic", {}).items():
        rows.append(f"| analytic optimum, {name.replace('_', ' ')} | gap to it {a['plan_gap_pct_median']:+.3f} % "
                    f"(median), its phases in {a['plans_with_its_phases']} of {len(a['seeds'])} plans "
                    f"| | reference {a['reference_gap_pct']:+.3f} % | | | | | | |")
    return "\n".join(rows)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--seeds", default="1,2,3")
    ap.add_argument("--cases", default=None, help="comma-separated case names (default: all)")
    ap.add_argument("--grid", default="fine", choices=sorted(GRIDS), help="the reference's grid")
    args = ap.parse_args()
    seeds = [int(s) for s in args.seeds.split(",")]
    names = set(args.cases.split(",")) if args.cases else None
    if args.quick and names is None:
        names = {c.name for c in cases(None)} - {"whole_line"}
    settings = OptimizerSettings.load(bundled.config_dir() / "optimizer.yaml")
    chosen = cases(names)
    first = chosen[0] if chosen else cases({"default_journey"})[0]
    optimize(JourneyProblem(first.sim, first.origin_m, first.destination_m, first.running_time_s,
                            segment_length_m=first.segment_length_m),
             dataclasses.replace(settings, time_budget_s=5.0))   # compile / load the caches
    grid = GRIDS[args.grid]
    out: dict = {"benchmark": "optimizer", "cpus": os.cpu_count(), "load_average_start": os.getloadavg()[0]}
    results = {}
    for case in chosen:
        out[case.name], results[case.name] = plan_case(case, settings, seeds, grid)
        print(json.dumps({case.name: out[case.name]}), file=sys.stderr, flush=True)   # progress
    default = next((c for c in chosen if c.name == "default_journey"), None)
    if default is not None:
        train = calibrated(args.quick)
        if train is not None:
            cal_case = dataclasses.replace(default, name="default_journey_calibrated",
                                           sim=default.sim.with_train(train),
                                           note=default.note + ", train calibrated on the bundled runs")
            out[cal_case.name], _ = plan_case(cal_case, settings, seeds, None)
        out["replan_second_half"] = replan_latency(default, results["default_journey"][0], args.quick)
        out["population_24_ms_median"] = executors(default, results["default_journey"][0])
    if names is None or "analytic" in names:
        out["analytic"] = analytic(settings, seeds, grid)
        print(json.dumps({"analytic": out["analytic"]}), file=sys.stderr, flush=True)
    out["load_average_end"] = os.getloadavg()[0]
    out["targets"] = TARGETS
    out["settings"] = {"stages": [dataclasses.asdict(s) for s in settings.stages], "popsize": settings.popsize,
                       "driveability": None if settings.driveability is None
                       else dataclasses.asdict(settings.driveability),
                       "phase_iterations": settings.phase_iterations, "phase_restarts": settings.phase_restarts,
                       "reference_grid": dataclasses.asdict(grid), "seeds": seeds}
    print(json.dumps(out, indent=2))
    print(table(out), file=sys.stderr)


if __name__ == "__main__":
    main()

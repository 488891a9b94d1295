"""``train-advisory optimize``: the energy-optimal plan (plan.json, plan.csv and the paper's figures)."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
from pathlib import Path

import numpy as np

from train_advisory.app.cli.common import (
    JourneyRequest,
    ProgressBar,
    add_journey_args,
    check_option,
    journey_request,
)
from train_advisory.errors import InputError
from train_advisory.io import resources
from train_advisory.io.atomic import atomic_path, write_text
from train_advisory.io.formats import load_line_file, load_train_file
from train_advisory.io.measured_run import read_run
from train_advisory.io.ttobench import load_ttobench_journey, load_ttobench_track
from train_advisory.io.wind_file import load_wind
from train_advisory.model.line import MAX_LINE_LENGTH_M
from train_advisory.planning import figures
from train_advisory.planning.executors import make_executor
from train_advisory.planning.measured import MeasuredJourney, measured_journey
from train_advisory.planning.multi_stop import assemble, plan_legs
from train_advisory.planning.on_time import DEFAULT_DRAWS, monte_carlo, optimize_on_time
from train_advisory.planning.optimizer import OptimizerSettings, optimize
from train_advisory.planning.plan import Plan, write_plan_csv
from train_advisory.planning.problem import JourneyProblem
from train_advisory.planning.timetable import check_passing_windows, resolve_running_time, timetable_run
from train_advisory.planning.uncertainty import (
    MAX_DRAWS,
    MAX_REACTION_DELAY_S,
    DriverModel,
    ParameterUncertainty,
    draw,
)
from train_advisory.sim.simulator import Simulator, concatenate
from train_advisory.units import j_to_kwh, mps_to_kmh

REFERENCE_GRIDS = ("coarse", "medium", "fine")   # planning/reference/problem.py GRIDS
# the options that name a journey (argparse dest -> the flag as typed)
JOURNEY_FLAGS = {"origin": "--from", "destination": "--to", "running_time": "--running-time", "margin": "--margin",
                 "journey": "--journey"}


def add_parser(sub) -> None:
    p: argparse.ArgumentParser = sub.add_parser("optimize", help="energy-optimal plan with CMA-ES: plan.json, "
                                                                 "plan.csv and figures")
    add_journey_args(p)
    p.add_argument("--margin", type=float, help="running time = minimum running time + PCT %%")
    p.add_argument("--segment-length", type=float, default=200.0, help="segment length, m (default 200)")
    p.add_argument("--executor", help="threads (default), processes[:N] or dask://HOST:PORT")
    p.add_argument("--reference", choices=REFERENCE_GRIDS, help="also solve the independent DP reference on "
                                                                "this grid (and the next two coarser ones, for its "
                                                                "error estimate) and report the gap: to the reference "
                                                                "under the settings' driveability rule (and to the "
                                                                "free one) for a driveable plan")
    p.add_argument("--settings", help="optimiser settings YAML (default config/optimizer.yaml)")
    p.add_argument("--seed", type=int, help="random seed (overrides the settings)")
    p.add_argument("--progress", action="store_true", help="show the progress bar even when not on a terminal")
    p.add_argument("--against", metavar="BAG", help="a measured run (rosbag2 folder or MCAP file): plan its journey "
                                                   "on its recorded running time and compare with its meter")
    p.add_argument("--calibration", metavar="REPORT", help="calibrate's report.json (or 'bundled': "
                                                           "config/calibration/report.json, the bundled train's): "
                                                           "a Monte Carlo of the plan under its parameter "
                                                           "uncertainty and a driver gives on_time_probability")
    p.add_argument("--on-time-probability", type=float, metavar="P",
                   help="the least-energy plan on time with probability >= P (0 < P < 1) in that Monte Carlo, "
                        "by the time reserve; needs --calibration")
    p.add_argument("--on-time-draws", type=int, default=DEFAULT_DRAWS,
                   help=f"draws of the Monte Carlo (default {DEFAULT_DRAWS})")
    p.add_argument("--reaction-delay", type=float, default=DriverModel().reaction_delay_s,
                   help="the driver's mean reaction delay, s (each draw's uniform on [0, 2x]; default 1)")
    p.add_argument("--out", required=True, help="output folder")
    p.set_defaults(func=run)


def _uncertainty(args) -> ParameterUncertainty | None:
    """The parameter uncertainty ``--calibration`` names (None without it), after the checks of
    the on-time options."""
    p = args.on_time_probability
    if p is not None:
        if not (math.isfinite(p) and 0.0 < p < 1.0):
            raise InputError("--on-time-probability", None, f"must be within (0, 1), got {p:g}")
        if args.calibration is None:
            raise InputError("--on-time-probability", None, "needs --calibration REPORT (the parameter uncertainty "
                                                            "to draw from)")
    if args.calibration is None:
        return None
    check_option("--reaction-delay", args.reaction_delay, 0.0, MAX_REACTION_DELAY_S, "s")
    if not 1 <= args.on_time_draws <= MAX_DRAWS:
        raise InputError("--on-time-draws", None, f"must be from 1 to {MAX_DRAWS}, got {args.on_time_draws}")
    path = resources.calibration_report_path() if args.calibration == "bundled" else Path(args.calibration)
    return ParameterUncertainty.load(path)


def _settings(args) -> OptimizerSettings:
    return OptimizerSettings.load(args.settings or resources.config_dir() / "optimizer.yaml")


def run(args) -> int:
    check_option("--segment-length", args.segment_length, 0.0, MAX_LINE_LENGTH_M, "m", low_open=True)
    check_option("--margin", args.margin, 0.0, 1000.0, "%")
    try:
        return _run_legs(args) if args.journey and args.journey.endswith(".json") else _run(args)
    except InputError as exc:   # the problem's bounds on segments (<= the line, how many) name the option
        if exc.field == "segment_length_m":
            raise InputError("--segment-length", None, exc.problem) from exc
        raise


def _run_legs(args) -> int:
    """A TTOBench journey (stops with windows, timing points): planned leg by leg."""
    if args.calibration is not None or args.on_time_probability is not None:
        raise InputError("--calibration" if args.calibration is not None else "--on-time-probability", None,
                         "not available for a TTOBench journey (planned leg by leg)")
    journey = load_ttobench_journey(args.journey)
    if args.line:
        line = load_line_file(args.line)
    else:
        track = resources.config_dir() / "ttobench" / "tracks" / f"{journey.track_id}.json"
        if not track.is_file():
            raise InputError(args.journey, "metadata.associated track",
                             f"no bundled track {journey.track_id!r}: give --line")
        line = load_ttobench_track(track)
    if not args.train:
        raise InputError(args.journey, None, "a TTOBench journey names no train: give --train")
    for dest, flag in JOURNEY_FLAGS.items():
        if dest != "journey" and getattr(args, dest) is not None:
            raise InputError(flag, None, "the journey file sets the stops and times")
    if args.restriction:
        raise InputError("--restriction", None, "not available for a TTOBench journey (planned leg by leg on its "
                                                "own track)")
    train = load_train_file(args.train)
    sim = Simulator(line, train, load_wind(args.wind) if args.wind else None)
    settings = _settings(args)
    executor = make_executor(args.executor)
    bar = ProgressBar(len(journey.legs) * sum(s.max_iterations for s in settings.stages), "optimize",
                      enabled=True if args.progress else None)
    count = {"n": 0}

    def progress(leg_index, rec):
        count["n"] += 1
        bar.update(count["n"], f"leg {leg_index + 1}/{len(journey.legs)}")

    try:
        legs = plan_legs(sim, journey, settings, executor=executor, segment_length_m=args.segment_length,
                         progress=progress)
    finally:
        bar.close()
        executor.close()
    planned = assemble(sim, legs)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    leg_dicts, segments = [], []
    for i, lp in enumerate(planned.legs):
        lr = lp.leg_result
        d = lp.plan.to_dict(baseline_energy_kwh=round(j_to_kwh(lp.baseline.net_energy_j), 3),
                            arrival_window_s=[lr.leg.arrival_earliest_s, lr.leg.arrival_latest_s],
                            departure_s=lr.departure_s,
                            timing_points=[dataclasses.asdict(w) for w in lr.problem.timing_points],
                            passing_time_s=[float(x) for x in lr.problem.passing(lp.plan.trajectory)[0]])
        segments += [{**s, "leg": i} for s in d.pop("segments")]
        leg_dicts.append(d)
    t = planned.totals
    doc = {
        "journey_id": journey.journey_id, "line_id": line.line_id, "train_id": train.train_id,
        "totals": {"energy_kwh": round(j_to_kwh(t.energy_j), 3),
                   "baseline_energy_kwh": round(j_to_kwh(t.baseline_energy_j), 3),
                   "saving_pct": round(t.saving_pct, 3), "running_time_s": round(t.running_time_s, 3),
                   "arrival_time_error_s": t.arrival_time_error_s, "final_position_error_m": t.final_position_error_m,
                   "final_speed_mps": t.final_speed_mps, "max_overspeed_mps": t.max_overspeed_mps,
                   "feasible": t.feasible},
        "legs": leg_dicts, "segments": segments,
    }
    write_text(out / "plan.json", json.dumps(doc, indent=1))
    write_plan_csv(out / "plan.csv", [lp.plan for lp in planned.legs])
    optimised = concatenate([lp.plan.trajectory for lp in planned.legs])
    with atomic_path(out / "fig6_population.png") as tmp:
        figures.fig6_population([rec for lr in legs for rec in lr.result.history], tmp)
    with atomic_path(out / "fig7_speed_energy.png") as tmp:
        figures.fig7_compare({"optimised": optimised,
                              "baseline (timetable driving)": concatenate([lp.baseline for lp in planned.legs])},
                             sim.profile, tmp, line.chainage)
    with atomic_path(out / "fig8_speed_altitude.png") as tmp:
        figures.fig8_altitude(optimised, line, sim.profile, tmp)
    for i, lp in enumerate(planned.legs):
        lr, plan, r = lp.leg_result, lp.plan, lp.plan.residuals
        print(f"leg {i + 1}: {lr.leg.origin_m:g} -> {lr.leg.destination_m:g} m, depart {lr.departure_s:g} s, "
              f"arrive {plan.trajectory.arrival_time_s:.1f} s (window {lr.leg.arrival_earliest_s}-"
              f"{lr.leg.arrival_latest_s} s), {plan.energy_kwh:.2f} kWh, "
              f"{'feasible' if r.feasible else 'NOT feasible'}")
    print(f"journey: {j_to_kwh(t.energy_j):.2f} kWh (baseline {j_to_kwh(t.baseline_energy_j):.2f} kWh, saving "
          f"{doc['totals']['saving_pct']:.1f} %); wrote {out / 'plan.json'}, plan.csv and 3 figures")
    return 0 if t.feasible else 1


def _against_request(args) -> tuple[JourneyRequest, MeasuredJourney]:
    """``--against BAG``: the measured run's journey (its line, train with the declared mass, wind,
    departure, arrival and recorded running time); ``--line``/``--train`` replace the files its
    RunInfo names (e.g. a calibrated train)."""
    for dest, flag in JOURNEY_FLAGS.items():
        if getattr(args, dest) is not None:
            raise InputError(flag, None, "--against takes the journey from the measured run")
    if args.restriction:
        raise InputError("--restriction", None, "--against plans the measured run's journey as it was driven")
    run = read_run(args.against, load_line_file(args.line) if args.line else None,
                   load_train_file(args.train) if args.train else None)
    measured = measured_journey(run)
    wind = load_wind(args.wind) if args.wind else run.wind
    return JourneyRequest(run.line, run.train, wind, measured.origin_m, measured.destination_m,
                          measured.running_time_s), measured


def _run(args) -> int:
    measured = None
    if args.against:
        req, measured = _against_request(args)
    else:
        req = journey_request(args)
    if args.margin is not None and args.running_time is not None:
        raise InputError("--margin", None, "give either --running-time or --margin, not both")
    if args.margin is not None and not args.margin >= 0:
        raise InputError("--margin", None, f"must be >= 0 %, got {args.margin:g}")
    if args.margin is None and req.running_time_s is None:
        raise InputError("--running-time", None, "give --running-time, --margin or a journey with a scheduled time")
    sim = Simulator(req.line, req.train, req.wind)
    origin, destination = req.origin_m, req.destination_m
    scheduled = resolve_running_time(sim, origin, destination, margin_pct=args.margin, source="--running-time",
                                     running_time_s=None if args.margin is not None else req.running_time_s)
    running_time, fastest = scheduled.running_time_s, scheduled.minimum_time
    settings = _settings(args)
    if args.seed is not None:
        settings = dataclasses.replace(settings, seed=args.seed)
    uncertainty = _uncertainty(args)
    windows = req.timing_points
    if windows and args.reference:
        raise InputError("--reference", None, "the reference has no timing points: a journey with passing windows "
                                              "has no gap to it (plan it without --reference)")
    check_passing_windows(windows, fastest, running_time, args.journey or "journey", req.line.chainage)
    problem = JourneyProblem(sim, origin, destination, running_time, segment_length_m=args.segment_length,
                             timing_points=windows)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    executor = make_executor(args.executor)
    total_iterations = (0 if settings.driveability is not None and settings.reference_start is not None
                        else sum(s.max_iterations for s in settings.stages))
    if settings.driveability is not None:
        total_iterations += settings.phase_iterations * settings.phase_restarts
    bar = ProgressBar(total_iterations, "optimize", enabled=True if args.progress else None)
    count = {"n": 0}

    def progress(rec):
        count["n"] += 1
        best = f"{rec.best_feasible_kwh:.1f} kWh" if np.isfinite(rec.best_feasible_kwh) else "no feasible yet"
        where = f"stage {rec.stage + 1}/{len(settings.stages)}" if rec.stage < len(settings.stages) else "phase search"
        bar.update(min(count["n"], total_iterations), f"{where} best {best}")

    on_time = None
    try:
        result = optimize(problem, settings, executor=executor, progress=progress)
        unwindowed = None
        if windows:   # what the passing windows cost: the same journey planned without them
            unwindowed = optimize(dataclasses.replace(problem, timing_points=()), settings, executor=executor)
        if uncertainty is not None:
            draws = draw(uncertainty, sim.train, args.on_time_draws, seed=settings.seed,
                         driver=DriverModel(reaction_delay_s=args.reaction_delay))
            if args.on_time_probability is not None:
                on_time = optimize_on_time(problem, settings, draws, args.on_time_probability, executor=executor,
                                           deterministic=result)
            else:
                mc = monte_carlo(problem, result.u, draws, plan_trajectory=result.trajectory)
    finally:
        bar.close()
        executor.close()
    if on_time is not None:
        if not on_time.met:
            raise InputError("--on-time-probability", None, f"{args.on_time_probability:g} cannot be met: "
                                                            f"{on_time.reason}")
        problem, result, mc = on_time.problem, on_time.result, on_time.on_time
    plan = Plan.from_command(problem, result.u, result.trajectory)
    baseline = timetable_run(sim, origin, destination, running_time)
    extra = {
        "baseline_energy_kwh": round(j_to_kwh(baseline.trajectory.net_energy_j), 3),
        "saving_pct": round(100 * (1 - plan.energy_j / baseline.trajectory.net_energy_j), 3),
        "minimum_running_time_s": round(fastest.running_time_s, 3),
        "start_energy_kwh": round(result.start_energy_kwh, 3),
        "evaluations": result.evaluations,
        "optimize_wall_s": round(result.wall_s, 3),
        "executor": executor.name,
    }
    if windows:
        t_pass, v_pass = problem.passing(plan.trajectory)
        extra["passing_windows"] = [
            {"position_m": round(float(req.line.chainage.chainage_m(w.position_m)), 3), "earliest_s": w.earliest_s,
             "latest_s": w.latest_s, "passing_time_s": round(float(t), 3), "passing_speed_mps": round(float(v), 3)}
            for w, t, v in zip(windows, t_pass, v_pass)]
        if unwindowed is not None and unwindowed.residuals.feasible:
            extra["without_windows_energy_kwh"] = round(unwindowed.energy_kwh, 3)
            extra["passing_windows_cost_kwh"] = round(plan.energy_kwh - unwindowed.energy_kwh, 3)
    if result.driveability is not None:   # the driveability rule of the settings, and what it costs
        d = result.driveability
        extra.update(driveable=d.meets_rule, changes_per_min=round(d.changes_per_min, 3),
                     short_phase_share=round(d.short_share, 3), n_phases=len(d.phases))
        if result.free_energy_kwh is not None:
            extra.update(free_energy_kwh=round(result.free_energy_kwh, 3),
                         driveability_cost_pct=round(result.driveability_cost_pct, 3))
    if uncertainty is not None:   # the plan's Monte Carlo (docs/optimiser.md, "On time with a known probability")
        extra.update(on_time_probability=round(mc.on_time_probability, 4), on_time_draws=mc.draws)
        if on_time is not None:
            extra.update(on_time_target=args.on_time_probability, time_reserve_s=round(on_time.time_reserve_s, 3),
                         reserve_cost_kwh=round(on_time.reserve_cost_kwh, 3),
                         reserve_cost_pct=round(on_time.reserve_cost_pct, 3),
                         deterministic_energy_kwh=round(on_time.deterministic.energy_kwh, 3),
                         deterministic_on_time_probability=round(on_time.deterministic_on_time.on_time_probability, 4),
                         reserve_steps=[{"time_reserve_s": round(st.time_reserve_s, 3),
                                         "energy_kwh": round(st.energy_kwh, 3),
                                         "on_time_probability": round(st.on_time_probability, 4)}
                                        for st in on_time.steps])
        extra.update({k: v for k, v in mc.summary().items() if k not in extra})
    runs = {"optimised": plan.trajectory, "baseline (timetable driving)": baseline.trajectory}
    if measured is not None:   # the paper's comparison: the plan against the measured driving, same time
        extra.update(measured_run=measured.run.run_id,
                     measured_energy_kwh=round(j_to_kwh(measured.measured_energy_j), 3),
                     measured_running_time_s=round(measured.running_time_s, 3),
                     saving_vs_measured_pct=round(100 * (1 - plan.energy_j / measured.measured_energy_j), 3))
        runs[f"measured ({measured.run.run_id})"] = measured.trajectory
    if args.reference:
        # a driveable plan against the reference under its own rule (and the free one beside it)
        from train_advisory.planning.gap import certify_references
        from train_advisory.planning.reference import GRIDS
        refs = certify_references(problem, GRIDS[args.reference], settings.driveability)
        extra.update(refs.figures(plan.energy_j))
    plan.write_json(out / "plan.json", **extra)   # every output atomically (io/atomic.py)
    write_plan_csv(out / "plan.csv", [plan])
    with atomic_path(out / "fig6_population.png") as tmp:
        figures.fig6_population(result.history, tmp)
    with atomic_path(out / "fig7_speed_energy.png") as tmp:
        figures.fig7_compare(runs, sim.profile, tmp, req.line.chainage)
    with atomic_path(out / "fig8_speed_altitude.png") as tmp:
        figures.fig8_altitude(plan.trajectory, req.line, sim.profile, tmp)
    r = plan.residuals
    if measured is not None:
        print(f"measured run {measured.run.run_id}: {extra['measured_energy_kwh']:.1f} kWh on the meter in "
              f"{measured.running_time_s:.1f} s; the plan saves {extra['saving_vs_measured_pct']:.1f} % of it")
    print(f"plan: {plan.energy_kwh:.1f} kWh in {plan.running_time_s:.1f} s "
          f"(baseline {extra['baseline_energy_kwh']:.1f} kWh, saving {extra['saving_pct']:.1f} %"
          + (f", reference{' under the rule' if 'gap_free_pct' in extra else ''} "
             f"{extra['reference_energy_kwh']:.1f} ± {extra['reference_error_kwh']:.1f} kWh, gap "
             f"{extra['gap_pct']:.2f} ± {extra['gap_error_pct']:.2f} %" if args.reference else "")
          + (f"; free reference {extra['free_reference_energy_kwh']:.1f} ± {extra['free_reference_error_kwh']:.1f}"
             f" kWh, gap {extra['gap_free_pct']:.2f} ± {extra['gap_free_error_pct']:.2f} %"
             if 'gap_free_pct' in extra else "") + ")")
    print(f"residuals: arrival {r.arrival_time_error_s:+.2f} s, position {r.final_position_error_m:+.2f} m, "
          f"final speed {r.final_speed_mps:.2f} m/s, overspeed {mps_to_kmh(r.max_overspeed_mps):.2f} km/h"
          f" -> {'feasible' if r.feasible else 'NOT feasible'}")
    if result.driveability is not None:
        d = result.driveability
        cost = (f", {result.driveability_cost_pct:+.2f} % against the free command "
                f"({result.free_energy_kwh:.1f} kWh)") if result.free_energy_kwh is not None else ""
        print(f"phases: {len(d.phases)}, {d.changes_per_min:.2f} changes a minute, {100 * d.short_share:.0f} % "
              f"under the minimum phase -> {'driveable' if d.meets_rule else 'NOT driveable'}{cost}")
    if uncertainty is not None:
        q = mc.arrival_error_quantiles_s
        print(f"on time: {100 * mc.on_time_probability:.1f} % of {mc.draws} draws (arrival error {q.p05:+.1f} to "
              f"{q.p95:+.1f} s for 90 % of them, {mc.wall_s:.1f} s)" + (
                  f"; time reserve {on_time.time_reserve_s:.2f} s for {100 * args.on_time_probability:g} %, "
                  f"{on_time.reserve_cost_kwh:+.2f} kWh ({on_time.reserve_cost_pct:+.2f} %) against the "
                  f"deterministic plan ({100 * on_time.deterministic_on_time.on_time_probability:.1f} % on time)"
                  if on_time is not None else ""))
        far = uncertainty.far_from(sim.train)
        if far:
            print("note: the draws are centred on the planning train, which is not the calibrated one: "
                  + ", ".join(f"{n} {z:+.0f} std" for n, z in far[:3])
                  + " from the report's values (plan with the calibrated train file for a centre that belongs "
                    "to the spread)")
    print(f"wrote {out / 'plan.json'}, plan.csv and 3 figures ({result.evaluations} evaluations, "
          f"{result.wall_s:.1f} s)")
    return 0 if r.feasible else 1

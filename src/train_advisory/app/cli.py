"""Command line: ``train-advisory <command>``; each command only translates files to core calls."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from train_advisory.errors import InputError
from train_advisory.io import resources as bundled
from train_advisory.io.command_file import load_command_file
from train_advisory.io.config_files import load_line, load_train
from train_advisory.io.journey_file import load_journey
from train_advisory.model.line import Line
from train_advisory.units import j_to_kwh, mps_to_kmh


def _load_line_any(path: str) -> Line:
    if path.endswith(".json"):
        from train_advisory.io.ttobench import load_ttobench_track
        return load_ttobench_track(path)
    return load_line(path)


def _load_train_any(path: str):
    if path.endswith(".json"):
        from train_advisory.io.ttobench import load_ttobench_train
        return load_ttobench_train(path)
    return load_train(path)




def _journey_setup(args):
    """Line, train, wind, origin, destination and running time from the arguments and the
    default journey."""
    from train_advisory.io.wind_file import load_wind
    journey = load_journey(args.journey or bundled.journey_path())
    line = _load_line_any(args.line) if args.line else load_line(bundled.line_path(journey.line_id))
    train = _load_train_any(args.train) if args.train else load_train(bundled.train_path(journey.train_id))
    wind = load_wind(args.wind) if args.wind else None
    same_line = line.line_id == journey.line_id
    if args.origin is None and not same_line:
        origin = 0.0
    else:
        origin = line.resolve_position(args.origin if args.origin is not None else journey.origin)
    if args.destination is None and not same_line:
        destination = line.length_m
    else:
        destination = line.resolve_position(args.destination if args.destination is not None else journey.destination)
    if destination <= origin:
        raise InputError("--to", None, f"destination {destination:g} m is not ahead of the origin {origin:g} m")
    running_time = args.running_time
    if running_time is None and same_line and args.origin is None and args.destination is None:
        running_time = journey.scheduled_running_time_s
    return line, train, wind, origin, destination, running_time


def _trajectory_summary(traj, destination_m: float) -> dict:
    return {
        "status": traj.status,
        "running_time_s": round(traj.running_time_s, 3),
        "net_energy_kwh": round(j_to_kwh(traj.net_energy_j), 3),
        "consumed_kwh": round(j_to_kwh(traj.consumed_total_j), 3),
        "regenerated_kwh": round(j_to_kwh(traj.regenerated_total_j), 3),
        "max_overspeed_kmh": round(mps_to_kmh(max(traj.max_overspeed_mps, 0.0)), 4),
        "final_position_error_m": round(traj.final_position_m - destination_m, 3),
        "final_speed_mps": round(traj.final_speed_mps, 4),
    }


def cmd_simulate(args) -> int:
    from train_advisory.planning.minimum_time import minimum_time_run
    from train_advisory.planning.timetable import timetable_run
    from train_advisory.sim.simulator import Simulator

    line, train, wind, origin, destination, running_time = _journey_setup(args)
    sim = Simulator(line, train, wind, dt_s=args.dt)
    if args.command:
        command = load_command_file(args.command)
        traj = sim.run(command, origin)
        driving = f"segment command from {args.command} ({len(command.u)} segments of {command.segment_length_m:g} m)"
    elif args.minimum_time or running_time is None:
        traj = minimum_time_run(sim, origin, destination).trajectory
        driving = "minimum-time run (full traction, hold at the limit, brake at the latest point)"
    else:
        run = timetable_run(sim, origin, destination, running_time)
        traj = run.trajectory
        driving = (f"timetable driving: the minimum-time profile capped at {mps_to_kmh(run.cruise_speed_mps):.1f} km/h "
                   f"to run in the scheduled {running_time:g} s (minimum {run.minimum_time.running_time_s:.1f} s)")
    summary = {"line_id": line.line_id, "train_id": train.train_id, "origin_m": origin,
               "destination_m": destination, "driving": driving, **_trajectory_summary(traj, destination)}
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(f"{line.name}: {origin / 1e3:.1f} km -> {destination / 1e3:.1f} km with {train.name}")
        print(f"  driving        {driving}")
        print(f"  ended          {traj.status} at {traj.final_position_m / 1e3:.3f} km "
              f"(error {summary['final_position_error_m']:+.2f} m, speed {traj.final_speed_mps:.2f} m/s)")
        m, s = divmod(traj.running_time_s, 60)
        print(f"  running time   {traj.running_time_s:.1f} s ({int(m)} min {s:04.1f} s)")
        print(f"  net energy     {summary['net_energy_kwh']:.1f} kWh (consumed {summary['consumed_kwh']:.1f}, "
              f"regenerated {summary['regenerated_kwh']:.1f})")
        print(f"  max overspeed  {summary['max_overspeed_kmh']:.2f} km/h")
    return 0


class ProgressBar:
    """A one-line progress bar on stderr (only when stderr is a terminal, or forced)."""

    def __init__(self, total: int, label: str, enabled: bool | None = None, width: int = 30):
        self.total = max(total, 1)
        self.label = label
        self.width = width
        self.enabled = sys.stderr.isatty() if enabled is None else enabled
        self.done = 0

    def update(self, done: int, note: str = ""):
        previous = int(100 * self.done / self.total)
        self.done = min(done, self.total)
        if not self.enabled or (int(100 * self.done / self.total) == previous and self.done < self.total):
            return
        filled = int(self.width * self.done / self.total)
        sys.stderr.write(f"\r{self.label} [{'#' * filled}{'.' * (self.width - filled)}] "
                         f"{100 * self.done / self.total:5.1f}% {note}   ")
        sys.stderr.flush()

    def close(self):
        if self.enabled:
            sys.stderr.write("\n")
            sys.stderr.flush()


def cmd_optimize_legs(args) -> int:
    """A TTOBench journey (stops with windows, timing points): planned leg by leg."""
    from train_advisory.io.ttobench import load_ttobench_journey, load_ttobench_track
    from train_advisory.io.wind_file import load_wind
    from train_advisory.planning.executors import make_executor
    from train_advisory.planning.multi_stop import plan_legs
    from train_advisory.planning.optimizer import OptimizerSettings
    from train_advisory.planning.plan import Plan
    from train_advisory.planning.timetable import timetable_run
    from train_advisory.sim.simulator import Simulator, concatenate

    journey = load_ttobench_journey(args.journey)
    if args.line:
        line = _load_line_any(args.line)
    else:
        track = bundled.config_dir() / "ttobench" / "tracks" / f"{journey.track_id}.json"
        if not track.is_file():
            raise InputError(args.journey, "metadata.associated track",
                             f"no bundled track {journey.track_id!r}: give --line")
        line = load_ttobench_track(track)
    if not args.train:
        raise InputError(args.journey, None, "a TTOBench journey names no train: give --train")
    for flag in ("origin", "destination", "running_time", "margin"):
        if getattr(args, flag) is not None:
            raise InputError(f"--{flag.replace('_', '-')}", None, "the journey file sets the stops and times")
    train = _load_train_any(args.train)
    sim = Simulator(line, train, load_wind(args.wind) if args.wind else None)
    settings = OptimizerSettings.load(args.settings or bundled.config_dir() / "optimizer.yaml")
    executor = make_executor(args.executor)
    bar = ProgressBar(len(journey.legs) * sum(p.max_iterations for p in settings.phases), "optimize",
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
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    leg_dicts, segments, baselines, plans = [], [], [], []
    for i, lr in enumerate(legs):
        plan = Plan.from_command(lr.problem, lr.result.u, lr.result.trajectory)
        if lr.problem.timing_points and lr.result.start is not None:
            # timetable driving ignores timing points; the start profile is that driving made to
            # meet them, so it is the fair baseline here
            base_traj = lr.result.start.trajectory
        else:
            base_traj = timetable_run(sim, lr.leg.origin_m, lr.leg.destination_m, lr.problem.running_time_s).trajectory
        d = plan.to_dict(baseline_energy_kwh=round(j_to_kwh(base_traj.net_energy_j), 3),
                         arrival_window_s=[lr.leg.arrival_earliest_s, lr.leg.arrival_latest_s],
                         departure_s=lr.departure_s,
                         timing_points=[w.__dict__ for w in lr.problem.timing_points],
                         passing_time_s=[float(x) for x in lr.problem.passing(plan.trajectory)[0]])
        segments += [{**s, "leg": i} for s in d.pop("segments")]
        leg_dicts.append(d)
        plans.append(plan)
        baselines.append(base_traj)
    energy = sum(p.energy_j for p in plans)
    base_energy = sum(b.net_energy_j for b in baselines)
    feasible = all(p.residuals.feasible for p in plans)
    doc = {
        "journey_id": journey.journey_id, "line_id": line.line_id, "train_id": train.train_id,
        "totals": {"energy_kwh": round(j_to_kwh(energy), 3), "baseline_energy_kwh": round(j_to_kwh(base_energy), 3),
                   "saving_pct": round(100 * (1 - energy / base_energy), 3),
                   "running_time_s": round(plans[-1].trajectory.arrival_time_s - plans[0].start_time_s, 3),
                   "arrival_time_error_s": max((p.residuals.arrival_time_error_s for p in plans), key=abs),
                   "final_position_error_m": max((p.residuals.final_position_error_m for p in plans), key=abs),
                   "final_speed_mps": max(p.residuals.final_speed_mps for p in plans),
                   "max_overspeed_mps": max(p.residuals.max_overspeed_mps for p in plans),
                   "feasible": feasible},
        "legs": leg_dicts, "segments": segments,
    }
    (out / "plan.json").write_text(json.dumps(doc, indent=1))
    from train_advisory.planning import figures as plots
    optimised = concatenate([p.trajectory for p in plans])
    plots.fig6_population([rec for lr in legs for rec in lr.result.history], out / "fig6_population.png")
    plots.fig7_compare({"optimised": optimised, "baseline (timetable driving)": concatenate(baselines)},
                       sim.profile, out / "fig7_speed_energy.png")
    plots.fig8_altitude(optimised, line, sim.profile, out / "fig8_speed_altitude.png")
    for i, (lr, plan) in enumerate(zip(legs, plans)):
        r = plan.residuals
        print(f"leg {i + 1}: {lr.leg.origin_m:g} -> {lr.leg.destination_m:g} m, depart {lr.departure_s:g} s, "
              f"arrive {plan.trajectory.arrival_time_s:.1f} s (window {lr.leg.arrival_earliest_s}-"
              f"{lr.leg.arrival_latest_s} s), {plan.energy_kwh:.2f} kWh, "
              f"{'feasible' if r.feasible else 'NOT feasible'}")
    print(f"journey: {j_to_kwh(energy):.2f} kWh (baseline {j_to_kwh(base_energy):.2f} kWh, saving "
          f"{doc['totals']['saving_pct']:.1f} %); wrote {out / 'plan.json'} and 3 figures")
    return 0 if feasible else 1


def cmd_optimize(args) -> int:
    if args.journey and args.journey.endswith(".json"):
        return cmd_optimize_legs(args)
    from train_advisory.planning.executors import make_executor
    from train_advisory.planning.minimum_time import minimum_time_run
    from train_advisory.planning.optimizer import OptimizerSettings, optimize
    from train_advisory.planning.plan import Plan
    from train_advisory.planning.problem import JourneyProblem
    from train_advisory.planning.timetable import timetable_run
    from train_advisory.sim.simulator import Simulator

    line, train, wind, origin, destination, running_time = _journey_setup(args)
    if args.margin is not None and args.running_time is not None:
        raise InputError("--margin", None, "give either --running-time or --margin, not both")
    sim = Simulator(line, train, wind)
    fastest = minimum_time_run(sim, origin, destination)
    if args.margin is not None:
        if args.margin < 0:
            raise InputError("--margin", None, f"must be >= 0 %, got {args.margin:g}")
        running_time = fastest.running_time_s * (1 + args.margin / 100)
    if running_time is None:
        raise InputError("--running-time", None, "give --running-time, --margin or a journey with a scheduled time")
    if running_time < fastest.running_time_s:
        raise InputError("--running-time", None, f"{running_time:.1f} s is below the minimum running time "
                                                 f"{fastest.running_time_s:.1f} s of this journey")
    settings = OptimizerSettings.load(args.settings or bundled.config_dir() / "optimizer.yaml")
    if args.seed is not None:
        settings = OptimizerSettings(**{**settings.__dict__, "seed": args.seed})
    problem = JourneyProblem(sim, origin, destination, running_time, segment_length_m=args.segment_length)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    executor = make_executor(args.executor)
    total_iterations = sum(p.max_iterations for p in settings.phases)
    bar = ProgressBar(total_iterations, "optimize", enabled=True if args.progress else None)
    count = {"n": 0}

    def progress(rec):
        count["n"] += 1
        best = f"{rec.best_feasible_kwh:.1f} kWh" if np.isfinite(rec.best_feasible_kwh) else "no feasible yet"
        bar.update(count["n"], f"phase {rec.phase + 1}/{len(settings.phases)} best {best}")

    try:
        result = optimize(problem, settings, executor=executor, progress=progress)
    finally:
        bar.close()
        executor.close()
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
    runs = {"optimised": plan.trajectory, "baseline (timetable driving)": baseline.trajectory}
    if args.reference:
        from train_advisory.planning.reference import GridSettings, solve_reference
        ref = solve_reference(problem, GridSettings(*REFERENCE_GRIDS[args.reference]))
        extra["reference_energy_kwh"] = round(ref.energy_kwh, 3)
        extra["gap_pct"] = round(100 * (plan.energy_j / ref.energy_j - 1), 3)
        extra["reference_grid"] = ref.grid.__dict__
    plan.write_json(out / "plan.json", **extra)
    from train_advisory.planning import figures as plots
    plots.fig6_population(result.history, out / "fig6_population.png")
    plots.fig7_compare(runs, sim.profile, out / "fig7_speed_energy.png")
    plots.fig8_altitude(plan.trajectory, line, sim.profile, out / "fig8_speed_altitude.png")
    r = plan.residuals
    print(f"plan: {plan.energy_kwh:.1f} kWh in {plan.running_time_s:.1f} s "
          f"(baseline {extra['baseline_energy_kwh']:.1f} kWh, saving {extra['saving_pct']:.1f} %"
          + (f", reference {extra['reference_energy_kwh']:.1f} kWh, gap {extra['gap_pct']:.2f} %" if args.reference
             else "") + ")")
    print(f"residuals: arrival {r.arrival_time_error_s:+.2f} s, position {r.final_position_error_m:+.2f} m, "
          f"final speed {r.final_speed_mps:.2f} m/s, overspeed {r.max_overspeed_mps * 3.6:.2f} km/h"
          f" -> {'feasible' if r.feasible else 'NOT feasible'}")
    print(f"wrote {out / 'plan.json'} and 3 figures ({result.evaluations} evaluations, {result.wall_s:.1f} s)")
    return 0 if r.feasible else 1


REFERENCE_GRIDS = {"coarse": (0.5, 21, 4), "fine": (0.25, 41, 8)}


def cmd_stack(args) -> int:
    from train_advisory.app.supervisor import Stack, load_stack
    return Stack(load_stack(args.config)).run()


def cmd_demo(args) -> int:
    """The stack on the bundled line and default journey, the simulated train following the advice
    in accelerated time; ends when the train has stopped, with a summary."""
    import os
    import random
    import tempfile

    from train_advisory.app.supervisor import NodeSpec, Stack, StackConfig
    from train_advisory.planning.timetable import timetable_run
    from train_advisory.sim.simulator import Simulator

    journey, line, train = bundled.journey_setup()
    params = str(bundled.config_dir() / "nodes.yaml")
    with tempfile.TemporaryDirectory(prefix="train-advisory-demo-") as tmp:
        summary_file = os.path.join(tmp, "summary.json")
        ros = ["--ros-args", "--params-file", params]
        nodes = [
            NodeSpec("wind", ["train-advisory-wind", *ros]),
            NodeSpec("replanner", ["train-advisory-replanner", *ros]),
            NodeSpec("rosbridge", ["train-advisory-bridge", *ros, "-p", f"port:={args.port}"]),
            NodeSpec("simulated_train", ["train-advisory-simulated-train", *ros, "-p", f"rate:={args.rate}",
                                         "-p", f"summary_file:={summary_file}",
                                         "-p", f"exit_on_arrival:={'false' if args.keep_serving else 'true'}"],
                     restart=False, exit_stack=True),
        ]
        domain = os.environ.get("ROS_DOMAIN_ID") or str(random.randint(30, 99))
        print(f"demo: {journey.journey_id} on {line.name}, x{args.rate:g} simulated time, ROS_DOMAIN_ID={domain}",
              flush=True)
        print(f"demo: driver display at http://127.0.0.1:{args.port}/ (rosbridge ws://127.0.0.1:{args.port})",
              flush=True)
        code = Stack(StackConfig(nodes, {"ROS_DOMAIN_ID": domain})).run()
        if not os.path.exists(summary_file):
            print("demo: the simulated train did not arrive", file=sys.stderr)
            return code or 1
        summary = json.loads(Path(summary_file).read_text())
    origin, destination = journey.positions_m(line)
    base = timetable_run(Simulator(line, train), origin, destination, journey.scheduled_running_time_s)
    summary["baseline_energy_kwh"] = j_to_kwh(base.trajectory.net_energy_j)
    summary["net_energy_kwh"] = j_to_kwh(summary["net_energy_j"])
    summary["saving_pct"] = 100 * (1 - summary["net_energy_kwh"] / summary["baseline_energy_kwh"])
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(f"demo: arrived {summary['arrival_time_error_s']:+.1f} s from the schedule, "
              f"{summary['final_position_error_m']:+.1f} m from the stop, max overspeed "
              f"{mps_to_kmh(summary['max_overspeed_mps']):.2f} km/h")
        print(f"demo: {summary['net_energy_kwh']:.1f} kWh following the advice, against "
              f"{summary['baseline_energy_kwh']:.1f} kWh for timetable driving on the same running time "
              f"({summary['saving_pct']:.1f} % saved)")
    return code


def cmd_calibrate(args) -> int:
    """Calibrate the train on measured runs, search the effect the model lacks, write the report."""
    from train_advisory.calibration.report import calibrate_runs, load_settings, write_outputs
    from train_advisory.io.measured_run import read_runs

    if not args.runs and not args.validate:
        ident_paths, valid_paths = bundled.bundled_runs()
        print(f"calibrate: the bundled runs ({len(ident_paths)} identification, {len(valid_paths)} validation; "
              f"bags/split.yaml)", flush=True)
    elif not args.runs:
        raise InputError("--runs", None, "give the identification bags with --runs BAG [BAG ...]")
    else:
        ident_paths, valid_paths = args.runs, args.validate or []
    settings_path = args.settings or str(bundled.config_dir() / "calibration.yaml")
    cal_settings, search_settings = load_settings(settings_path)
    line = _load_line_any(args.line) if args.line else None
    train = _load_train_any(args.train) if args.train else None
    bar = ProgressBar(len(ident_paths) + len(valid_paths) + 24, "calibrate",
                      enabled=True if args.progress else None)
    done = [0]

    def step(note: str):
        done[0] += 1
        bar.update(done[0], note)

    ident = read_runs(ident_paths, line, train)
    step("identification bags read")
    valid = read_runs(valid_paths, line, train)
    step("validation bags read")
    rejected = ident.errors + valid.errors
    for err in rejected:
        print(f"calibrate: skipped bag: {err}", file=sys.stderr)
    runs_i, runs_v = ident.runs, valid.runs
    if not runs_i:
        bar.close()
        raise InputError("--runs", None, "no usable identification run (every bag was rejected)")
    nominal = train or load_train(bundled.train_path(runs_i[0].train.train_id))
    for r in runs_i + runs_v:
        if r.train.train_id != nominal.train_id:
            print(f"calibrate: skipped run {r.run_id}: train {r.train.train_id}, not {nominal.train_id}",
                  file=sys.stderr)
    runs_i = [r for r in runs_i if r.train.train_id == nominal.train_id]
    runs_v = [r for r in runs_v if r.train.train_id == nominal.train_id]
    report = calibrate_runs(runs_i, runs_v, nominal, cal_settings, search_settings, rejected, progress=step)
    step("figures")
    files = write_outputs(report, args.out, plots=not args.no_plots)
    bar.update(bar.total, "done")
    bar.close()
    d = report.to_dict()
    err = d["error_pct"]

    def f(x):
        return "   -  " if x is None else f"{x:6.2f}"

    print(f"calibrate: {len(runs_i)} identification, {len(runs_v)} validation runs, {len(rejected)} bags rejected; "
          f"{report.wall_s:.1f} s")
    print("  energy error (%)   identification  validation")
    for name in ("nominal", "calibrated", "with_effects"):
        print(f"  {name:<18} {f(err[name]['identification'])}          {f(err[name]['validation'])}")
    sel = d["effects"]["selected"]
    if sel:
        for e in sel:
            params = ", ".join(f"{k}={v:.4g}" for k, v in e["parameters"].items())
            print(f"  effect found: {e['id']} ({params}), held-out error "
                  f"-{e['evidence']['error_reduction_pct']:.0f} %")
    else:
        print("  effect found: none")
    if d["effects"]["unexplained"]:
        print(f"  residual unexplained: {' '.join(d['effects']['notes'])}")
    print(f"  wrote {', '.join(str(files[k]) for k in ('report', 'train'))}"
          + (f", {files['markdown']}" if "markdown" in files else ""))
    return 0


def _add_journey_args(p: argparse.ArgumentParser):
    p.add_argument("--line", help="line file (YAML, or TTOBench track JSON); default: the journey's line")
    p.add_argument("--train", help="train file (YAML, or TTOBench train JSON); default: the journey's train")
    p.add_argument("--journey", help=f"journey file; default: config/journeys/{bundled.DEFAULT_JOURNEY}.yaml")
    p.add_argument("--from", dest="origin", help="origin: station name or position in m")
    p.add_argument("--to", dest="destination", help="destination: station name or position in m")
    p.add_argument("--wind", help="wind file (YAML/JSON: position_m, along_track_mps)")
    p.add_argument("--running-time", type=float, help="scheduled running time, s (default: the journey's)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="train-advisory", description="Energy-optimal driver advisory system")
    sub = parser.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("simulate", help="simulate one run: running time, net energy, max overspeed")
    _add_journey_args(p)
    g = p.add_mutually_exclusive_group()
    g.add_argument("--command", help="segment command file (YAML/JSON, or a plan.json)")
    g.add_argument("--minimum-time", action="store_true", help="the minimum-time run")
    p.add_argument("--dt", type=float, default=0.5, help="RK4 time step, s (default 0.5)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("optimize", help="energy-optimal plan with CMA-ES: plan.json and figures")
    _add_journey_args(p)
    p.add_argument("--margin", type=float, help="running time = minimum running time + PCT %%")
    p.add_argument("--segment-length", type=float, default=200.0, help="segment length, m (default 200)")
    p.add_argument("--executor", help="threads (default), processes[:N] or dask://HOST:PORT")
    p.add_argument("--reference", choices=sorted(REFERENCE_GRIDS), help="also solve the DP reference and report "
                                                                        "the gap")
    p.add_argument("--settings", help="optimiser settings YAML (default config/optimizer.yaml)")
    p.add_argument("--seed", type=int, help="random seed (overrides the settings)")
    p.add_argument("--progress", action="store_true", help="show the progress bar even when not on a terminal")
    p.add_argument("--out", required=True, help="output folder")
    p.set_defaults(func=cmd_optimize)

    p = sub.add_parser("stack", help="start the node stack from a YAML description (restarts, signals)")
    p.add_argument("--config", required=True, help="stack YAML, e.g. config/stack/demo.yaml")
    p.set_defaults(func=cmd_stack)

    p = sub.add_parser("calibrate", help="calibrate the train on measured runs (bags), find the missing effect")
    p.add_argument("--runs", nargs="+", metavar="BAG", help="identification bags (rosbag2 folders); default: the "
                   "bundled runs of bags/split.yaml")
    p.add_argument("--validate", nargs="+", metavar="BAG", default=[], help="validation bags, never used to fit")
    p.add_argument("--line", help="line file; default: config/lines/<RunInfo.line_id>.yaml")
    p.add_argument("--train", help="train file; default: config/trains/<RunInfo.train_id>.yaml")
    p.add_argument("--settings", help="calibration settings YAML (default config/calibration.yaml)")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG figures and report.md")
    p.add_argument("--progress", action="store_true", help="show the progress bar even when not on a terminal")
    p.add_argument("--out", required=True, help="output folder")
    p.set_defaults(func=cmd_calibrate)

    p = sub.add_parser("demo", help="the main job: the stack with a simulated train following the advice")
    p.add_argument("--rate", type=float, default=10.0, help="simulated seconds per wall second (default 10)")
    p.add_argument("--keep-serving", action="store_true", help="keep the stack up after the train has stopped")
    p.add_argument("--port", type=int, default=9090, help="rosbridge and driver display port (default 9090)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=cmd_demo)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except InputError as exc:
        print(f"train-advisory: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

"""``train-advisory simulate``: one run, its running time, net energy and maximum overspeed
(``--csv FILE``: the run itself, one row per recorded step)."""

from __future__ import annotations

import argparse
import json

import numpy as np

from train_advisory.app.cli.common import (
    add_journey_args,
    check_option,
    check_output_file,
    journey_request,
    trajectory_summary,
)
from train_advisory.errors import InputError
from train_advisory.io.command_file import load_command_file
from train_advisory.io.csv_files import write_csv
from train_advisory.planning.minimum_time import minimum_time_run
from train_advisory.planning.timetable import timetable_run
from train_advisory.sim import simulator
from train_advisory.sim.simulator import Simulator, Trajectory
from train_advisory.units import mps_to_kmh

# --csv FILE, one row per recorded step (see docs/usage.md)
TRAJECTORY_CSV_COLUMNS = ("t_s", "position_m", "speed_mps", "accel_mps2", "u", "power_w", "consumed_j",
                          "regenerated_j", "speed_limit_mps", "traction_n", "electric_brake_n", "pneumatic_brake_n")


def add_parser(sub) -> None:
    p: argparse.ArgumentParser = sub.add_parser("simulate", help="simulate one run: running time, net energy, "
                                                                 "max overspeed")
    add_journey_args(p)
    g = p.add_mutually_exclusive_group()
    g.add_argument("--command", help="segment command file (YAML/JSON, or a plan.json)")
    g.add_argument("--minimum-time", action="store_true", help="the minimum-time run")
    p.add_argument("--dt", type=float, default=0.5, help="RK4 time step, s (default 0.5)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--csv", metavar="FILE", help="write the trajectory (one row per step) to FILE")
    p.set_defaults(func=run)


def run(args) -> int:
    check_option("--dt", args.dt, simulator.MIN_DT_S, simulator.MAX_DT_S, "s")
    check_output_file("--csv", args.csv)
    try:
        return _run(args)
    except InputError as exc:   # the simulator's own bounds (steps = time limit / dt) name --dt here
        if exc.source == simulator.SOURCE and exc.field == "dt_s":
            raise InputError("--dt", None, exc.problem) from exc
        raise


def _run(args) -> int:
    req = journey_request(args)
    line, train, origin, destination = req.line, req.train, req.origin_m, req.destination_m
    sim = Simulator(line, train, req.wind, dt_s=args.dt)
    if args.command:
        command = load_command_file(args.command, line.chainage)
        traj = sim.run(command, origin)
        driving = f"segment command from {args.command} ({len(command.u)} segments of {command.segment_length_m:g} m)"
    elif args.minimum_time or req.running_time_s is None:
        traj = minimum_time_run(sim, origin, destination).trajectory
        driving = "minimum-time run (full traction, hold at the limit, brake at the latest point)"
    else:
        timetable = timetable_run(sim, origin, destination, req.running_time_s)
        traj = timetable.trajectory
        driving = (f"timetable driving: the minimum-time profile capped at "
                   f"{mps_to_kmh(timetable.cruise_speed_mps):.1f} km/h to run in the scheduled "
                   f"{req.running_time_s:g} s (minimum {timetable.minimum_time.running_time_s:.1f} s)")
    if args.csv:
        write_trajectory_csv(args.csv, traj, sim)
    chainage = line.chainage
    summary = {"line_id": line.line_id, "train_id": train.train_id, "direction": line.direction.label,
               "origin_m": chainage.chainage_m(origin), "destination_m": chainage.chainage_m(destination),
               "driving": driving, **trajectory_summary(traj, destination)}
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(f"{line.name}: {summary['origin_m'] / 1e3:.1f} km -> {summary['destination_m'] / 1e3:.1f} km "
              f"({line.direction.label} chainage) with {train.name}")
        print(f"  driving        {driving}")
        print(f"  ended          {traj.status} at {chainage.chainage_m(traj.final_position_m) / 1e3:.3f} km "
              f"(error {summary['final_position_error_m']:+.2f} m, speed {traj.final_speed_mps:.2f} m/s)")
        m, s = divmod(round(traj.running_time_s, 1), 60)   # 1139.96 s is 19 min 00.0 s, not 18 min 60.0 s
        print(f"  running time   {traj.running_time_s:.1f} s ({int(m)} min {s:04.1f} s)")
        print(f"  net energy     {summary['net_energy_kwh']:.1f} kWh (consumed {summary['consumed_kwh']:.1f}, "
              f"regenerated {summary['regenerated_kwh']:.1f})")
        print(f"  max overspeed  {summary['max_overspeed_kmh']:.2f} km/h")
        if args.csv:
            print(f"  wrote          {args.csv} ({len(traj.t_s)} steps)")
    return 0


def write_trajectory_csv(path: str, traj: Trajectory, sim: Simulator) -> None:
    """``--csv FILE``: :data:`TRAJECTORY_CSV_COLUMNS`, one row per step of ``traj``; ``position_m``
    is the head's chainage on the line; the speed limit is the whole-train limit at the head's
    position (``sim.profile``); the forces are the driving forces at the step's start (N)."""
    limit = sim.profile.speed_limit_mps(traj.position_m)
    chainage_m = np.asarray(sim.line.chainage.chainage_m(traj.position_m), dtype=float)
    forces = sim.forces(traj)
    columns = (traj.t_s, chainage_m, traj.speed_mps, traj.accel_mps2, traj.u, traj.power_w, traj.consumed_j,
               traj.regenerated_j, limit, forces.traction_n, forces.electric_brake_n, forces.pneumatic_brake_n)
    # a write error (no permission, a full disk) is an OutputError naming the file: one line, exit 2,
    # the file left as it was
    write_csv(path, TRAJECTORY_CSV_COLUMNS, zip(*(c.tolist() for c in columns)))

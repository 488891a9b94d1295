"""``train-advisory demo``: the main job. The stack on the bundled line and default journey, the
simulated train following the advice in accelerated time; ends when the train has stopped, with a
summary against timetable driving on the same running time."""

from __future__ import annotations

import argparse
import json
import os
import random
import sys
import tempfile
from pathlib import Path

from train_advisory.app.supervisor import NodeSpec, Stack, StackConfig
from train_advisory.io import resources
from train_advisory.planning.timetable import timetable_run
from train_advisory.sim.simulator import Simulator
from train_advisory.units import j_to_kwh, mps_to_kmh


def add_parser(sub) -> None:
    p: argparse.ArgumentParser = sub.add_parser("demo", help="the main job: the stack with a simulated train "
                                                             "following the advice")
    p.add_argument("--rate", type=float, default=10.0, help="simulated seconds per wall second (default 10)")
    p.add_argument("--keep-serving", action="store_true", help="keep the stack up after the train has stopped")
    p.add_argument("--port", type=int, default=9090, help="rosbridge and driver display port (default 9090)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=run)


def run(args) -> int:
    journey, line, train = resources.journey_setup()
    params = str(resources.config_dir() / "nodes.yaml")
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

"""``train-advisory demo``: the main job. The stack on the bundled line and default journey, the
simulated train following the advice in accelerated time; ends when the train has stopped, with a
summary against timetable driving on the same running time.

The demo's node set is ``config/stack/demo.yaml`` (the bundled copy), the one definition that
``train-advisory stack --config config/stack/demo.yaml`` runs too and that ``docker/stack.yaml``
and ``config/launch/advisory.launch.py`` are checked against (``tests/app/test_deploy_files.py``).
The command line only adds parameters to it (:func:`demo_stack`).

The demo succeeds only when the simulated train arrived within the tolerances
(:func:`arrival_problems`): the planning tolerances plus a closed-loop margin. Otherwise it says
why on stderr and exits 1, without claiming an energy saving.

The summary sets what the first plan promised (``planned_energy_kwh``, ``planned_saving_pct``:
its prediction to the stop, as the first advice carried it) beside what the closed loop achieved
(``net_energy_kwh``, ``saving_pct``), both against timetable driving on the same running time,
and the difference in points (``execution_loss_pct``). With ``--json`` stdout is that one JSON
document; every other line goes to stderr.

``--service N``: a day of N journeys in one stack, the journey and its return in turn (the
simulated train turns at each terminus, the replanner with it). The summary then has
``journeys`` (one summary as above each), the day's energy against timetable driving, and what
each node held at each arrival (``rss_mb``, ``threads``, ``open_fds`` and their ``growth_pct``
from the first arrival to the last: :mod:`~train_advisory.app.node_resources`).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import random
import sys
import tempfile
from dataclasses import replace
from pathlib import Path, PurePosixPath

from train_advisory.app.cli.stack import add_foxglove_arguments, with_foxglove
from train_advisory.app.node_resources import ArrivalWatch
from train_advisory.app.supervisor import Stack, StackConfig, load_stack
from train_advisory.errors import InputError
from train_advisory.io import resources
from train_advisory.planning.problem import Tolerances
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
    p.add_argument("--journey", help="journey file (default: the bundled default journey; e.g. "
                                     "config/journeys/belfort_besancon.yaml, the return journey)")
    p.add_argument("--line", help="line file for every node (default: the journey's bundled line; e.g. one with "
                                  "neutral sections, config/README.md)")
    p.add_argument("--service", type=int, default=1, metavar="N",
                   help="a day of N journeys in one stack: the journey and its return in turn (default 1)")
    p.add_argument("--return-journey", help="the journey back for --service (default: the default journey's "
                                            "return, config/journeys/belfort_besancon.yaml)")
    p.add_argument("--param", action="append", default=[], metavar="NODE.NAME:=VALUE",
                   help="a node's parameter for this run, over config/nodes.yaml, e.g. "
                        "simulated_train.reaction_delay_s:=0 (an ideal driver); repeatable")
    add_foxglove_arguments(p)
    p.set_defaults(func=run)


def node_parameters(values: list[str], nodes: set[str]) -> dict[str, list[str]]:
    """``--param NODE.NAME:=VALUE`` arguments as ``-p NAME:=VALUE`` per node. Raises InputError
    naming the argument when it is not of that form or names a node the demo does not run."""
    out: dict[str, list[str]] = {}
    for value in values:
        target, sep, given = value.partition(":=")
        node, dot, name = target.partition(".")
        if not (sep and dot and node and name and given.strip()):
            raise InputError("--param", None, f"{value!r} is not NODE.NAME:=VALUE (e.g. "
                                              f"simulated_train.reaction_delay_s:=0)")
        if node not in nodes:
            raise InputError("--param", None, f"{value!r}: the demo runs no node {node!r} (it runs "
                                              f"{', '.join(sorted(nodes))})")
        out.setdefault(node, []).append(f"{name}:={given}")
    return out


DEMO_STACK = PurePosixPath("config/stack/demo.yaml")   # under the bundled data
DEFAULT_RETURN = "config/journeys/belfort_besancon.yaml"   # the default journey's return

# What the closed loop may add to the planning tolerances. The plan itself arrives within
# Tolerances() (5 s, 10 m, 0.5 km/h) and aims 3 s early (the replanner's time reserve); the
# simulated driver follows it, a replan comes every 20 s or on drift, and the train stops at the
# platform by sight: measured -2.0 to +1.5 s and 0.1-0.2 m short (2026-12-22; 1.5 to 10.5 s late
# before the reserve). A margin of another 5 s (10 s in all) and 5 m (15 m in all, where the stop
# by sight ends within a metre) passes every healthy run and still fails anything like a train that
# stops kilometres short or minutes late. The speed limit gets no margin: the stack's promise is a
# plan never over the limit by more than the overspeed tolerance, and the closed loop must keep it.
CLOSED_LOOP_MARGIN = Tolerances(arrival_time_s=5.0, final_position_m=5.0, final_speed_mps=0.0, overspeed_mps=0.0)


def arrival_problems(summary: dict, tolerances: Tolerances = Tolerances(),
                     margin: Tolerances = CLOSED_LOOP_MARGIN) -> list[str]:
    """Why the simulated train's run (its summary file) did not arrive within the tolerances plus
    the closed-loop margin; empty when it did. A missing or non-finite figure is a problem too."""
    figures = {}
    problems = []
    for key in ("arrival_time_error_s", "final_position_error_m", "max_overspeed_mps"):
        value = summary.get(key)
        try:
            figures[key] = float(value)
        except (TypeError, ValueError):
            problems.append(f"{key} is missing from the summary ({value!r})")
            continue
        if not math.isfinite(figures[key]):
            problems.append(f"{key} is {figures.pop(key)}")
    late = figures.get("arrival_time_error_s", 0.0)
    limit = tolerances.arrival_time_s + margin.arrival_time_s
    if abs(late) > limit:
        problems.append(f"arrived {abs(late):.1f} s {'late' if late > 0 else 'early'} (allowed ±{limit:g} s)")
    past = figures.get("final_position_error_m", 0.0)
    limit = tolerances.final_position_m + margin.final_position_m
    if abs(past) > limit:
        problems.append(f"stopped {abs(past):.1f} m {'past' if past > 0 else 'short of'} the stop "
                        f"(allowed ±{limit:g} m)")
    over = figures.get("max_overspeed_mps", 0.0)
    limit = tolerances.overspeed_mps + margin.overspeed_mps
    if over > limit:
        problems.append(f"{mps_to_kmh(over):.2f} km/h over the speed limit (allowed {mps_to_kmh(limit):.2f} km/h)")
    return problems


def promised(summary: dict) -> dict:
    """The first plan's promise against the same baseline, and what the execution lost (points);
    None where the simulated train did not record the first plan's prediction."""
    planned_j = summary.get("planned_energy_j")
    if not isinstance(planned_j, (int, float)) or not math.isfinite(planned_j):
        return {"planned_energy_kwh": None, "planned_saving_pct": None, "execution_loss_pct": None}
    planned_kwh = j_to_kwh(planned_j)
    planned_pct = 100 * (1 - planned_kwh / summary["baseline_energy_kwh"])
    return {"planned_energy_kwh": planned_kwh, "planned_saving_pct": planned_pct,
            "execution_loss_pct": planned_pct - summary["saving_pct"]}


@contextlib.contextmanager
def _stdout_to_stderr(active: bool):
    """File descriptor 1 pointed at stderr inside the block (for this process and the processes it
    starts), when ``active``."""
    if not active:
        yield
        return
    sys.stdout.flush()
    saved = os.dup(1)
    os.dup2(2, 1)
    try:
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


def demo_stack_file() -> Path:
    path = resources.bundled_path(DEMO_STACK)
    if path is None:
        raise InputError(str(resources.data_dir() / DEMO_STACK), None, "the demo's stack file is not installed")
    return path


def _config_file(path: str) -> str:
    """``config/X`` as the demo has always read it: from :func:`resources.config_dir` (which
    ``$TRAIN_ADVISORY_CONFIG`` replaces)."""
    parts = PurePosixPath(path).parts
    return str(resources.config_dir().joinpath(*parts[1:])) if parts[:1] == ("config",) else path


def demo_stack(*, port: int, rate: float, summary_file: str, exit_on_arrival: bool, domain: str,
               journey_file: str | None = None, foxglove_port: int | None = None, foxglove_origins=(),
               foxglove_allow_null_origin: bool = False, service_journeys: int = 1,
               return_journey_file: str | None = None, params: list[str] = (),
               line_file: str | None = None) -> StackConfig:
    """The stack of ``config/stack/demo.yaml`` with what the command line sets: the bridge's
    port; the simulated train's rate, summary file and exit_on_arrival; ``ROS_DOMAIN_ID``; the
    journey of the replanner and the simulated train; the ``--param`` values (last: they win); the
    Foxglove endpoint when ``foxglove_port`` is given (:func:`stack.with_foxglove`)."""
    if foxglove_port is not None and foxglove_port == port:
        raise InputError("--foxglove-port", None, f"{foxglove_port} is the rosbridge port (--port) too: choose "
                                                  f"another (Foxglove's default is 8765)")
    path = demo_stack_file()
    base = load_stack(path)
    journey = ([f"journey_file:={journey_file}"] if journey_file else []) + \
        ([f"line_file:={line_file}"] if line_file else [])
    overrides = {
        "rosbridge": [f"port:={port}"],
        "replanner": journey,
        "simulated_train": [f"rate:={rate}", f"summary_file:={summary_file}",
                            f"exit_on_arrival:={'true' if exit_on_arrival else 'false'}", *journey,
                            *([f"service_journeys:={service_journeys}", f"return_journey_file:={return_journey_file}"]
                              if service_journeys > 1 else [])],
    }
    missing = sorted(set(overrides) - {n.name for n in base.nodes})
    if missing:
        raise InputError(str(path), "nodes", f"the demo needs the nodes {', '.join(missing)}")
    for node, values in node_parameters(list(params), {n.name for n in base.nodes}).items():
        overrides[node] = [*overrides.get(node, []), *values]   # after the demo's own: the user's win
    nodes = []
    for node in base.nodes:
        command = [_config_file(arg) if i and node.command[i - 1] == "--params-file" else arg
                   for i, arg in enumerate(node.command)]
        extra = overrides.get(node.name, [])
        if extra and "--ros-args" not in command:
            command.append("--ros-args")
        for value in extra:
            command += ["-p", value]
        nodes.append(replace(node, command=command))
    config = replace(base, nodes=nodes, env={**base.env, "ROS_DOMAIN_ID": domain})
    return with_foxglove(config, foxglove_port, foxglove_origins, params_file=_config_file("config/nodes.yaml"),
                         allow_null_origin=foxglove_allow_null_origin)


def judged(summary: dict, journey_file: str | None, line_file: str | None = None) -> dict:
    """One journey's summary (the simulated train's) with its verdict and its energy against
    timetable driving on the same running time."""
    out = dict(summary)
    journey, line, train = resources.journey_setup(journey_file, line_file)
    problems = arrival_problems(out)
    out["arrived_within_tolerances"] = not problems
    out["problems"] = problems
    route = journey.route(line)
    base = timetable_run(Simulator(route.line, train), route.origin_m, route.destination_m,
                         journey.scheduled_running_time_s)
    out["baseline_energy_kwh"] = j_to_kwh(base.trajectory.net_energy_j)
    out["net_energy_kwh"] = j_to_kwh(out["net_energy_j"])
    out["saving_pct"] = 100 * (1 - out["net_energy_kwh"] / out["baseline_energy_kwh"])
    out.update(promised(out))
    return out


def day_summary(journeys: list[dict], wanted: int, resources_report: dict) -> dict:
    """The day of service: each journey's summary, the day's energy and the nodes' resources."""
    problems = [f"journey {i + 1} ({j.get('journey_id', '?')}): {p}" for i, j in enumerate(journeys)
                for p in j["problems"]]
    if len(journeys) < wanted:
        problems.append(f"only {len(journeys)} of {wanted} journeys arrived")
    net = sum(j["net_energy_kwh"] for j in journeys)
    base = sum(j["baseline_energy_kwh"] for j in journeys)
    return {"journeys": journeys, "arrived_within_tolerances": not problems, "problems": problems,
            "net_energy_kwh": net, "baseline_energy_kwh": base,
            "saving_pct": 100 * (1 - net / base) if base else None, **resources_report}


def run(args) -> int:
    journey_file = str(Path(args.journey).resolve()) if getattr(args, "journey", None) else None
    service = getattr(args, "service", 1)
    return_file = getattr(args, "return_journey", None)
    if service < 1:
        raise InputError("--service", None, f"{service} journeys: at least 1")
    if return_file:
        return_file = str(Path(return_file).resolve())
    elif service > 1:
        if journey_file is not None:
            raise InputError("--return-journey", None, "--service with --journey needs the journey back")
        return_file = _config_file(DEFAULT_RETURN)
    line_file = str(Path(args.line).resolve()) if getattr(args, "line", None) else None
    journey, line, train = resources.journey_setup(journey_file, line_file)
    journey.route(line)                        # a journey off the line is named before any node starts
    if service > 1:
        resources.journey_setup(return_file, line_file)   # a bad return journey is named before any node starts
    with tempfile.TemporaryDirectory(prefix="train-advisory-demo-") as tmp:
        summary_file = os.path.join(tmp, "summary.json")
        domain = os.environ.get("ROS_DOMAIN_ID") or str(random.randint(30, 99))
        foxglove_port = getattr(args, "foxglove_port", None)
        config = demo_stack(port=args.port, rate=args.rate, summary_file=summary_file,
                            exit_on_arrival=not args.keep_serving, domain=domain, journey_file=journey_file,
                            foxglove_port=foxglove_port, foxglove_origins=getattr(args, "foxglove_origin", []),
                            foxglove_allow_null_origin=getattr(args, "foxglove_allow_null_origin", False),
                            service_journeys=service, return_journey_file=return_file,
                            params=getattr(args, "param", []), line_file=line_file)
        say = sys.stderr if args.json else sys.stdout     # with --json, stdout is the summary alone
        day = f", a day of {service} journeys" if service > 1 else ""
        print(f"demo: {journey.journey_id} on {line.name}{day}, x{args.rate:g} simulated time, "
              f"ROS_DOMAIN_ID={domain}", file=say, flush=True)
        print(f"demo: driver display at http://127.0.0.1:{args.port}/ (rosbridge ws://127.0.0.1:{args.port})",
              file=say, flush=True)
        if foxglove_port is not None:
            print(f"demo: Foxglove WebSocket at ws://127.0.0.1:{foxglove_port} (Foxglove, Lichtblick)", file=say,
                  flush=True)
        with _stdout_to_stderr(args.json):   # the nodes inherit it: nothing of theirs reaches stdout either
            stack = Stack(config)
            with ArrivalWatch(summary_file, stack.node_pids) as watch:
                code = stack.run()
        if not os.path.exists(summary_file):
            print("demo: the simulated train did not arrive", file=sys.stderr)
            return code or 1
        raw = json.loads(Path(summary_file).read_text())
    files = [journey_file, return_file]
    journeys = [judged(j, files[i % 2], line_file) for i, j in enumerate(raw.get("journeys") or [raw])]
    if service == 1:
        summary = {**journeys[0], "journeys": journeys, **watch.report()}
    else:
        summary = day_summary(journeys, service, watch.report())
    problems = summary["problems"]
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        for i, j in enumerate(journeys):
            which = f"journey {i + 1} ({j.get('journey_id', '?')}): " if service > 1 else ""
            print(f"demo: {which}arrived {j['arrival_time_error_s']:+.1f} s from the schedule, "
                  f"{j['final_position_error_m']:+.1f} m from the stop, max overspeed "
                  f"{mps_to_kmh(j['max_overspeed_mps']):.2f} km/h")
            if not j["problems"]:
                print(f"demo: {which}{j['net_energy_kwh']:.1f} kWh following the advice, against "
                      f"{j['baseline_energy_kwh']:.1f} kWh for timetable driving on the same running time "
                      f"({j['saving_pct']:.1f} % saved)")
                if j["planned_saving_pct"] is not None:
                    print(f"demo: {which}the first plan promised {j['planned_energy_kwh']:.1f} kWh "
                          f"({j['planned_saving_pct']:.1f} % saved): {j['execution_loss_pct']:.2f} points "
                          f"lost in the execution")
        if service > 1 and summary["saving_pct"] is not None:
            print(f"demo: the day: {summary['net_energy_kwh']:.1f} kWh against {summary['baseline_energy_kwh']:.1f} "
                  f"kWh ({summary['saving_pct']:.1f} % saved)")
            for name, rss in sorted(summary["rss_mb"].items()):
                print(f"demo: {name}: {' '.join(f'{v:.0f}' for v in rss)} MB at each arrival, "
                      f"threads {summary['threads'][name]}, open descriptors {summary['open_fds'][name]}")
    if problems:
        print(f"demo: failed: the train did not arrive within the tolerances: {'; '.join(problems)}",
              file=sys.stderr)
        return 1
    return code

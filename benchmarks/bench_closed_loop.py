"""The closed loop's promise kept: ``demo`` runs of the default journey and its return, each judged
on its arrival error and its execution loss (the first plan's promised saving less the achieved
one, points). Real processes over DDS (ROS_DOMAIN_ID 79). Prints one JSON object.

    .venv/bin/python benchmarks/bench_closed_loop.py [--runs 3] [--controller-runs 1] [--no-lead-runs 1]
                                                     [--loaded-runs 1] [--rate 10]

Per journey: ``--runs`` quiet runs with the demo's driver (config/nodes.yaml: a person, a 1 s
reaction delay and a 0.5 m/s speed-holding band, shown each change of phase 1 s before its point by
the replanner's ``advice_lead_s``), ``--controller-runs`` with a controller (no delay, no band),
``--no-lead-runs`` with the person shown each change at its point (``advice_lead_s`` 0), and
``--loaded-runs`` with the demo's driver while another process keeps one core busy. The loss per
cause, from the medians: ``reaction_and_band`` (the person's runs less the controller's),
``without_the_lead`` (what the person would lose more if each change were shown at its point),
``replanning_and_the_rest`` (what the controller still loses: replans that did not get through at
x10, the stop by sight, the 0.5 s control period, the model's and the engine's differences), and
what the time reserve costs the promise (the first plan without the reserve less the one with it,
planned offline on the same engine). Targets: loss at most 0.5 points and arrival within 5 s in
every quiet run, loss at most 1.0 point loaded.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

BIN = Path(sys.executable).parent
ROOT = Path(__file__).resolve().parents[1]
JOURNEYS = {"default": ROOT / "config/journeys/besancon_belfort.yaml",
            "return": ROOT / "config/journeys/belfort_besancon.yaml"}
CONTROLLER = ["simulated_train.reaction_delay_s:=0.0", "simulated_train.speed_band_mps:=0.0"]
NO_LEAD = ["replanner.advice_lead_s:=0.0"]


def busy(stop_at: float) -> None:
    while time.monotonic() < stop_at:
        pass


def demo(journey: Path, rate: float, params: list[str], loaded: bool) -> dict:
    env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE",
                                                                         "LOCALHOST"), "ROS_DOMAIN_ID": "79"}
    hog = None
    if loaded:   # one core kept busy by another process for the whole run
        hog = multiprocessing.Process(target=busy, args=(time.monotonic() + 3600.0,), daemon=True)
        hog.start()
    start = time.monotonic()
    try:
        proc = subprocess.run([str(BIN / "train-advisory"), "demo", "--json", "--journey", str(journey), "--rate",
                               str(rate), "--port", "9479", *[a for p in params for a in ("--param", p)]],
                              capture_output=True, text=True, env=env)
    finally:
        if hog is not None:
            hog.terminate()
            hog.join()
    try:
        s = json.loads(proc.stdout)
    except ValueError:
        return {"error": "demo gave no summary", "returncode": proc.returncode, "stderr_tail": proc.stderr[-1500:]}
    return {"arrival_time_error_s": round(s["arrival_time_error_s"], 2),
            "final_position_error_m": round(s["final_position_error_m"], 2),
            "max_overspeed_kmh": round(3.6 * s["max_overspeed_mps"], 2),
            "planned_saving_pct": round(s["planned_saving_pct"], 2), "saving_pct": round(s["saving_pct"], 2),
            "execution_loss_pct": round(s["execution_loss_pct"], 2),
            "replans_over_budget": proc.stderr.count("over its"),
            "replans_missing_punctuality": proc.stderr.count("misses a punctuality tolerance"),
            # control steps (0.5 simulated s) driven by the plan shown because no advice came in 1.5 s
            "late_advice_steps": s.get("late_advice_steps"),
            "wall_s": round(time.monotonic() - start, 1)}


def reserve_cost_pct(journey: Path, reserve_s: float) -> dict:
    """The first plan's energy with and without the time reserve (offline, the replanner's settings)."""
    from train_advisory.io import resources
    from train_advisory.planning.optimizer import OptimizerSettings, optimize
    from train_advisory.planning.problem import JourneyProblem
    from train_advisory.sim.simulator import Simulator

    j, line, train = resources.journey_setup(journey)
    route = j.route(line)
    sim = Simulator(line.in_direction(route.direction), train)
    settings = OptimizerSettings.load(ROOT / "config/optimizer.yaml")
    energy = {}
    for reserve in (0.0, reserve_s):
        problem = JourneyProblem(sim, route.origin_m, route.destination_m, j.scheduled_running_time_s,
                                 segment_origin_m=route.origin_m, time_reserve_s=reserve)
        energy[reserve] = optimize(problem, settings).energy_kwh
    return {"without_kwh": round(energy[0.0], 1), "with_kwh": round(energy[reserve_s], 1),
            "cost_pct": round(100.0 * (energy[reserve_s] / energy[0.0] - 1.0), 2)}


def median(runs: list[dict], key: str) -> float | None:
    values = [r[key] for r in runs if key in r]
    return round(statistics.median(values), 2) if values else None


def difference(loss: dict, a: str, b: str) -> float | None:
    return None if loss[a] is None or loss[b] is None else round(loss[a] - loss[b], 2)


def measure(journeys: list[str], runs: int = 3, controller_runs: int = 1, no_lead_runs: int = 1,
            loaded_runs: int = 1, rate: float = 10.0) -> dict:
    """Every run of each kind per journey, the loss per cause and the targets (the module docstring)."""
    out: dict = {"date": time.strftime("%Y-%m-%d"), "rate": rate, "journeys": {}}
    ok = True
    for name in journeys:
        journey = JOURNEYS[name]
        quiet = [demo(journey, rate, [], False) for _ in range(runs)]
        controller = [demo(journey, rate, CONTROLLER, False) for _ in range(controller_runs)]
        no_lead = [demo(journey, rate, NO_LEAD, False) for _ in range(no_lead_runs)]
        loaded = [demo(journey, rate, [], True) for _ in range(loaded_runs)]
        loss = {kind: median(r, "execution_loss_pct")
                for kind, r in (("person", quiet), ("controller", controller), ("no_lead", no_lead))}
        targets = {
            "quiet_loss_at_most_0.5": all(r.get("execution_loss_pct", 99.0) <= 0.5 for r in quiet),
            "quiet_arrival_within_5_s": all(abs(r.get("arrival_time_error_s", 99.0)) <= 5.0 for r in quiet),
            "loaded_loss_at_most_1.0": all(r.get("execution_loss_pct", 99.0) <= 1.0 for r in loaded),
        }
        ok = ok and all(targets.values())
        out["journeys"][name] = {
            "quiet": quiet, "controller": controller, "no_advice_lead": no_lead, "one_core_loaded": loaded,
            "loss_per_cause_points": {"reaction_and_band": difference(loss, "person", "controller"),
                                      "without_the_lead": difference(loss, "no_lead", "person"),
                                      "replanning_and_the_rest": loss["controller"]},
            "time_reserve": reserve_cost_pct(journey, 3.0),
            "targets": targets}
    out["targets_met"] = ok
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--controller-runs", type=int, default=1)
    ap.add_argument("--no-lead-runs", type=int, default=1)
    ap.add_argument("--loaded-runs", type=int, default=1)
    ap.add_argument("--rate", type=float, default=10.0)
    ap.add_argument("--journeys", default="default,return")
    args = ap.parse_args()
    print(json.dumps(measure(args.journeys.split(","), args.runs, args.controller_runs, args.no_lead_runs,
                             args.loaded_runs, args.rate), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Node-stack benchmark: replan latency inside the replanner node, state-to-advice latency, RSS of
the whole stack, and rosbridge fan-out. Real processes, real DDS on loopback (ROS_DOMAIN_ID 77).
Prints one JSON object.

    .venv/bin/python benchmarks/bench_stack.py [--seconds 60] [--clients 1,10,50]

- replan latency: ``replan_wall_s`` of every plan the replanner publishes while the simulated
  train drives the default journey at 10x (the first plan, with its larger budget, apart).
- state-to-advice: a test node publishes a TrainState (wall-clock stamps) to a second replanner
  and times the first Advice at that position (the replanner advises after each state it takes;
  samples at random phases of its 0.5 s timer). Target: p95 at most 0.1 s.
- RSS: the sum over the stack's processes (wind, replanner, simulated train, bridge) from /proc.
- fan-out: C websocket clients subscribe to /advisory/advice through the bridge while a node
  publishes it at 50 Hz; messages per second delivered in total, and the share each client got.
- first plan: the default journey sent (``--journeys`` times, a new id each) to a ready replanner
  with a train standing at the origin; the wall time until its plan is published.
- execution loss: ``--closed-loop-runs`` whole ``demo`` runs per journey with the demo's driver and
  with a controller (``bench_closed_loop.py``): the loss per run and per cause.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

BIN = Path(sys.executable).parent
ROOT = Path(__file__).resolve().parents[1]
PARAMS = str(ROOT / "config" / "nodes.yaml")
DOMAIN = 77
ORIGIN_M = 51_900.0   # the default journey's origin on the line's chainage
ENV = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "ROS_DOMAIN_ID": str(DOMAIN)}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def rss_mb(pid: int) -> float:
    total = 0.0
    pids = [pid]
    try:
        children = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
        pids += [int(c) for c in children]
    except OSError:
        pass
    for p in pids:
        try:
            for line in Path(f"/proc/{p}/status").read_text().splitlines():
                if line.startswith("VmRSS:"):
                    total += int(line.split()[1]) / 1024.0
        except OSError:
            pass
    return total


LOG_DIR = Path(tempfile.mkdtemp(prefix="bench_stack_"))


def start(cmd: list[str]) -> subprocess.Popen:
    """A node process; its log in LOG_DIR (named by the executable and the start order)."""
    log = LOG_DIR / f"{len(list(LOG_DIR.iterdir())):02d}_{Path(cmd[0]).name}.log"
    with log.open("wb") as f:
        return subprocess.Popen(cmd, env=ENV, stdout=f, stderr=subprocess.STDOUT)


def stop(procs) -> None:
    import signal

    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    for p in procs:
        try:
            p.wait(timeout=20)
        except subprocess.TimeoutExpired:
            p.kill()


def first_plan_after_journey(node, spin_for, count: int) -> list[dict]:
    """Send the default journey (a new journey_id each time, departing in an hour on the wall
    clock) to the replanner on ``/journey`` and time the first plan published for it."""
    from train_advisory_msgs.msg import AdvisoryPlan, Journey

    from train_advisory.io import resources
    from train_advisory.ros.common import LATCHED

    j, line, _ = resources.journey_setup()
    route = j.route(line)
    plans: list = []
    node.create_subscription(AdvisoryPlan, "/advisory/plan", lambda m: plans.append((time.monotonic(), m)), LATCHED)
    pub = node.create_publisher(Journey, "/journey", LATCHED)
    spin_for(30.0, lambda: pub.get_subscription_count() > 0)
    runs = []
    for k in range(count):
        journey_id = f"bench_first_plan_{k}"
        departure = time.time() + 3600.0
        t0 = time.monotonic()
        pub.publish(Journey(journey_id=journey_id, line_id=j.line_id, train_id=j.train_id,
                            origin_m=route.origin_m, destination_m=route.destination_m, departure_time_s=departure,
                            scheduled_arrival_time_s=departure + j.scheduled_running_time_s))
        spin_for(30.0, lambda journey_id=journey_id: any(m.journey_id == journey_id for _, m in plans))
        got = [(t, m) for t, m in plans if m.journey_id == journey_id]
        if got:
            t, m = got[0]
            runs.append({"journey_id": journey_id, "received_s": round(t - t0, 3),
                         "replan_wall_s": round(m.replan_wall_s, 3), "status": int(m.status)})
        spin_for(2.0)
    return runs


def pct(xs, q):
    return round(float(np.percentile(xs, q)), 4) if len(xs) else None


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=60.0, help="closed-loop run time for replan latency and RSS")
    ap.add_argument("--clients", default="1,10,50")
    ap.add_argument("--journeys", type=int, default=5, help="journeys sent to a ready replanner (first-plan time)")
    ap.add_argument("--closed-loop-runs", type=int, default=1,
                    help="demo runs per journey and driver for the execution loss per run and per cause "
                         "(bench_closed_loop.py's; 0: none)")
    args = ap.parse_args()

    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from train_advisory_msgs.msg import Advice, AdvisoryPlan, TrainState
    from websockets.sync.client import connect

    from train_advisory.ros.common import LATCHED, STREAM, to_stamp

    rclpy.init(domain_id=DOMAIN)
    node = rclpy.create_node("bench_stack")
    ex = SingleThreadedExecutor()
    ex.add_node(node)

    def spin_for(seconds, until=lambda: False):
        end = time.monotonic() + seconds
        while time.monotonic() < end and not until():
            ex.spin_once(timeout_sec=0.05)

    out = {}
    # -- the closed loop: replan latency in the node, RSS -----------------------------------------
    port = free_port()
    ros = ["--ros-args", "--params-file", PARAMS]
    procs = [start([str(BIN / "train-advisory-wind"), *ros]),
             start([str(BIN / "train-advisory-replanner"), *ros]),
             start([str(BIN / "train-advisory-bridge"), *ros, "-p", f"port:={port}"]),
             start([str(BIN / "train-advisory-simulated-train"), *ros, "-p", "rate:=10.0", "-p",
                    "exit_on_arrival:=false"])]
    plans = []
    node.create_subscription(AdvisoryPlan, "/advisory/plan", plans.append, LATCHED)
    rss = []
    t_end = time.monotonic() + args.seconds
    try:
        while time.monotonic() < t_end:
            spin_for(2.0)
            rss.append(sum(rss_mb(p.pid) for p in procs))
    finally:
        stop(procs)
    walls = [p.replan_wall_s for p in plans if p.replan_wall_s > 0]
    first, later = walls[:1], walls[1:]
    out["replan_in_node"] = {"plans": len(walls), "first_plan_at_stack_start_s": round(first[0], 3) if first else None,
                             "p50_s": pct(later, 50), "p95_s": pct(later, 95), "sim_rate": 10.0}
    out["stack_rss_mb"] = {"median": round(statistics.median(rss), 1) if rss else None,
                           "max": round(max(rss), 1) if rss else None, "processes": len(procs)}

    # -- state to advice --------------------------------------------------------------------------
    repl = start([str(BIN / "train-advisory-replanner"), *ros, "-p", "use_sim_time:=false", "-p",
                  f"departure_time_s:={time.time() + 3600}", "-p", "initial_budget_s:=5.0"])
    pub = node.create_publisher(TrainState, "/train/state", STREAM)
    latest = {}
    node.create_subscription(Advice, "/advisory/advice", lambda m: latest.update(a=m, t=time.monotonic()), STREAM)
    lat = []
    rng = np.random.default_rng(1)
    try:
        # a train standing at the origin (the replanner plans for a train it has a state of)
        def standing():
            msg = TrainState(position_m=ORIGIN_M, speed_mps=0.0)
            msg.header.stamp = to_stamp(time.time())
            pub.publish(msg)

        standing_timer = node.create_timer(0.5, standing)
        spin_for(60.0, lambda: "a" in latest and latest["a"].plan_id != "")
        # then a journey sent to the ready replanner: the wall time until its first plan is published
        # (what a train standing at the origin waits for), and the plan's own replan_wall_s
        first_plans = first_plan_after_journey(node, spin_for, args.journeys)
        node.destroy_timer(standing_timer)
        s = ORIGIN_M
        for k in range(40):
            s += 7.0
            msg = TrainState(position_m=s, speed_mps=0.0 if k == 0 else 7.0)
            msg.header.stamp = to_stamp(time.time())
            t0 = time.monotonic()
            pub.publish(msg)
            spin_for(3.0, lambda s=s: "a" in latest and abs(latest["a"].position_m - s) < 1e-6)
            if abs(latest["a"].position_m - s) < 1e-6:
                lat.append(latest["t"] - t0)
            spin_for(float(rng.uniform(0.0, 0.5)))   # do not lock onto the advice timer's phase
    finally:
        stop([repl])
    out["first_plan_after_journey_s"] = {
        "journeys": len(first_plans), "median": pct([f["received_s"] for f in first_plans], 50),
        "max": round(max(f["received_s"] for f in first_plans), 3) if first_plans else None,
        "replan_wall_median": pct([f["replan_wall_s"] for f in first_plans], 50), "runs": first_plans}
    out["state_to_advice_s"] = {"samples": len(lat), "p50": pct(lat, 50), "p95": pct(lat, 95),
                                "advice_period_s": 0.5}

    # -- rosbridge fan-out ------------------------------------------------------------------------
    port = free_port()
    bridge = start([str(BIN / "train-advisory-bridge"), "--ros-args", "-p", f"port:={port}"])
    pub_a = node.create_publisher(Advice, "/advisory/advice", STREAM)
    fan = []
    try:
        for _ in range(100):
            try:
                socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
                break
            except OSError:
                time.sleep(0.2)
        for n_clients in [int(c) for c in args.clients.split(",")]:
            stop_flag = threading.Event()
            counts = [0] * n_clients
            conns = contextlib.ExitStack()
            socks = [conns.enter_context(connect(f"ws://127.0.0.1:{port}")) for _ in range(n_clients)]

            def reader(i, ws, counts=counts, stop_flag=stop_flag):
                while not stop_flag.is_set():
                    try:
                        ws.recv(timeout=0.2)
                        counts[i] += 1
                    except TimeoutError:
                        continue
                    except Exception:  # noqa: BLE001 - closed
                        return

            for ws in socks:
                ws.send(json.dumps({"op": "subscribe", "topic": "/advisory/advice", "queue_length": 50}))
            threads = [threading.Thread(target=reader, args=(i, ws), daemon=True) for i, ws in enumerate(socks)]
            for t in threads:
                t.start()
            # warm up until every client gets messages, then measure 5 s at 50 Hz
            rate_hz, warm_end = 50.0, time.monotonic() + 20
            while time.monotonic() < warm_end and min(counts) == 0:
                pub_a.publish(Advice(action="hold"))
                spin_for(1 / rate_hz)
            base = list(counts)
            sent, t0 = 0, time.monotonic()
            while time.monotonic() - t0 < 5.0:
                pub_a.publish(Advice(action="hold", u=float(sent)))
                sent += 1
                spin_for(max(0.0, t0 + sent / rate_hz - time.monotonic()))
            spin_for(0.5)
            got = [c - b for c, b in zip(counts, base)]
            fan.append({"clients": n_clients, "published_per_s": round(sent / 5.0, 1),
                        "delivered_per_s_total": round(sum(got) / 5.0, 1),
                        "min_share": round(min(got) / sent, 3),
                        "median_share": round(statistics.median(got) / sent, 3)})
            stop_flag.set()
            conns.close()
    finally:
        stop([bridge])
    out["rosbridge_fan_out"] = fan
    node.destroy_node()
    rclpy.try_shutdown()
    if args.closed_loop_runs > 0:
        # the execution loss per run and per cause: the default journey and its return, the demo's
        # driver (a person) and a controller, each a whole demo (bench_closed_loop.py)
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from bench_closed_loop import measure
        loop = measure(["default", "return"], runs=args.closed_loop_runs, controller_runs=args.closed_loop_runs,
                       no_lead_runs=0, loaded_runs=0)
        out["execution_loss"] = {
            name: {"runs_points": [r.get("execution_loss_pct") for r in j["quiet"]],
                   "controller_runs_points": [r.get("execution_loss_pct") for r in j["controller"]],
                   "per_cause_points": {k: v for k, v in j["loss_per_cause_points"].items() if v is not None},
                   "arrival_time_error_s": [r.get("arrival_time_error_s") for r in j["quiet"]]}
            for name, j in loop["journeys"].items()}
    out["node_logs"] = str(LOG_DIR)
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()

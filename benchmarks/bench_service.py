"""A day of service: ``demo --service N`` (default 10: the default journey and its return in turn)
in one stack, real processes over DDS (ROS_DOMAIN_ID 78). Prints one JSON object: each journey's
arrival error, saving, the first plan's promise and the execution loss, and per node the resident
memory, threads and open descriptors at each arrival with their growth from the first arrival to
the last (target: at most 5 % each).

    .venv/bin/python benchmarks/bench_service.py [--journeys 10] [--rate 10]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

BIN = Path(sys.executable).parent


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--journeys", type=int, default=10)
    ap.add_argument("--rate", type=float, default=10.0)
    ap.add_argument("--port", type=int, default=9478)
    args = ap.parse_args()
    env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE",
                                                                         "LOCALHOST"), "ROS_DOMAIN_ID": "78"}
    start = time.monotonic()
    proc = subprocess.run([str(BIN / "train-advisory"), "demo", "--service", str(args.journeys), "--rate",
                           str(args.rate), "--json", "--port", str(args.port)], capture_output=True, text=True,
                          env=env)
    wall = time.monotonic() - start
    try:
        day = json.loads(proc.stdout)
    except ValueError:
        print(json.dumps({"error": "demo gave no summary", "returncode": proc.returncode,
                          "stderr_tail": proc.stderr[-2000:]}, indent=2))
        return 1
    growth = day.get("growth_pct", {})
    worst = max((g for node in growth.values() for g in node.values() if g is not None), default=None)
    print(json.dumps({
        "journeys": args.journeys, "rate": args.rate, "wall_s": round(wall, 1), "returncode": proc.returncode,
        "arrived_within_tolerances": day["arrived_within_tolerances"], "problems": day["problems"],
        "saving_pct": day["saving_pct"],
        "per_journey": [{k: j.get(k) for k in ("journey_id", "arrival_time_error_s", "final_position_error_m",
                                               "saving_pct", "planned_saving_pct", "execution_loss_pct", "wall_s")}
                        for j in day["journeys"]],
        "rss_mb": day["rss_mb"], "threads": day["threads"], "open_fds": day["open_fds"],
        "growth_pct": growth, "worst_growth_pct": worst, "growth_target_met": worst is not None and worst <= 5.0,
    }, indent=2))
    return proc.returncode


if __name__ == "__main__":
    sys.exit(main())

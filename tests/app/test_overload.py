"""An overloaded computer: with every core saturated by other processes for the
whole demo, the train still arrives on time (within 10 s), at the stop (within 15 m) and never over
the limit, and a replan that misses its budget keeps the last plan.

Slow (marked ``slow``; ``-m "not slow"`` leaves it out): one whole ``train-advisory demo`` under
load, about 2.5 minutes of wall time on 2 cores. The load is one ``while True: pass`` per core
(plain priority, each in its own session, with a parent-death signal), killed in a ``finally``
block; a process listing at the end checks that none of them, and none of the demo's nodes, is
left running.

What happens to a replan over its budget is read from two places:

- the replanner's stderr: one INFO line per *installed* plan, ``plan ID (REASON, STATUS[: WHY]):
  from ...`` (``ros/replanner_node.py`` ``replan_job``); a result that is not installed is a WARN
  line with its reason (``replan (drift) not installed: replan took 0.61 s, over its 0.45 s budget;
  plan ID kept (degraded)``), one per such replan;
- a probe on ``/advisory/plan``, which gets every publication: each installed plan, and the kept
  plan again after each degraded replan, its ``status_reason`` that replan's reason
  (``session.install``: :func:`plan_acceptable` refuses a degraded result while a plan exists).

Over budget, a replan's result is installed only when there was no plan to keep (the first plan:
a degraded plan beats none); every other one leaves the plan that was there, same id and command.
The same holds for every degraded replan, whatever its reason: the demo has a couple that miss a
punctuality tolerance near the stop in every run, so the kept-plan check always has cases, while a
replan over its 0.45 s budget is rare even with every core busy (the search stops on its budget;
the run's figures, printed with ``-rA``, count them).
"""

import ctypes
import json
import os
import re
import signal
import subprocess
import sys
import time
import uuid
from collections import Counter
from pathlib import Path
from typing import NamedTuple

import pytest

rclpy = pytest.importorskip("rclpy")
from browser import free_port  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from ros_support import BIN  # noqa: E402
from ros_support import Probe as ProbeNode  # noqa: E402
from train_advisory_msgs.msg import AdvisoryPlan  # noqa: E402

from train_advisory.app.cli import demo  # noqa: E402
from train_advisory.planning.problem import Tolerances  # noqa: E402
from train_advisory.ros.common import STREAM  # noqa: E402

pytestmark = pytest.mark.slow

HOGS = max(2, len(os.sched_getaffinity(0)))     # one per core this process may run on: all of them busy
DEMO_TIMEOUT_S = 600.0
# "plan 5bd453932356 (no plan, ok): from 51900 m at 0.0 s, 1540.8 kWh to the stop"
# "plan 0c1d... (period, degraded: replan took 0.61 s, over its 0.45 s budget): from ..."
PLAN_LINE = re.compile(r"\[replanner\]: plan (?P<id>[0-9a-f]+) \((?P<reason>[a-z ]+), (?P<status>[a-z]+)"
                       r"(?:: (?P<why>.*))?\): from ")
OVER_BUDGET = re.compile(r"replan took [0-9.]+ s, over its [0-9.]+ s budget")
# the probe keeps every plan publication (the stack's latched QoS is depth 1: the newest only)
EVERY_PLAN = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)


def _killed_with_the_test():
    """In the hog, between fork and exec: SIGKILL when the test's process dies (Linux)."""
    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL))   # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def start_hogs(marker: str, hogs: list[subprocess.Popen]) -> None:
    """``HOGS`` busy loops at plain priority, each in its own session, into ``hogs`` (so that a
    failure half way still leaves every one started in the caller's list)."""
    for _ in range(HOGS):
        hogs.append(subprocess.Popen([sys.executable, "-c", "while True: pass", marker], start_new_session=True,
                                     stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                     preexec_fn=_killed_with_the_test))


def cpu_seconds(pid: int) -> float:
    """user + system CPU time of a running process (/proc/PID/stat)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def processes_with(fragment: str) -> list[str]:
    """The process listing: 'PID command line' of each process whose command line has ``fragment``."""
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit() and int(entry.name) != os.getpid():
            try:
                argv = (entry / "cmdline").read_bytes().split(b"\0")
            except OSError:
                continue                 # gone meanwhile
            line = " ".join(a.decode(errors="replace") for a in argv if a)
            if fragment in line:
                found.append(f"{entry.name} {line}")
    return found


class Published(NamedTuple):
    """One /advisory/plan publication, as far as this test looks at it."""

    plan_id: str
    status: int
    reason: str
    u: tuple[float, ...]
    replan_wall_s: float      # the wall time of the replan just done (installed or not)


class Probe(ProbeNode):
    """A test-side node on the demo's domain: every /advisory/plan publication and the replanner's
    latest diagnostics."""

    def __init__(self, domain: int):
        super().__init__(domain, "overload_probe")
        self.plans: list[Published] = []
        self.replanner: dict[str, str] = {}
        self.node.create_subscription(AdvisoryPlan, "/advisory/plan", self.on_plan, EVERY_PLAN)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self.on_diagnostics, STREAM)

    def on_plan(self, msg):
        self.plans.append(Published(msg.plan_id, msg.status, msg.status_reason, tuple(msg.u), msg.replan_wall_s))

    def on_diagnostics(self, msg):
        for status in msg.status:
            if status.name == "train_advisory/replanner":
                self.replanner = {kv.key: kv.value for kv in status.values}


def kept_after_degraded(plans: list[Published]) -> Counter:
    """Each publication after a degraded replan (over its budget, or missing a tolerance) once a
    plan existed is the plan published before it, unchanged (id and command). Their reasons,
    counted."""
    kept: Counter = Counter()
    for before, now in zip(plans, plans[1:]):
        if now.status == AdvisoryPlan.STATUS_DEGRADED and before.plan_id:
            assert (now.plan_id, now.u) == (before.plan_id, before.u), \
                f"a degraded replan replaced plan {before.plan_id} by {now.plan_id}: {now.reason}"
            kept[now.reason] += 1
    return kept


def test_with_every_core_saturated_the_train_arrives_on_time_and_a_replan_over_budget_keeps_the_last_plan(
        ros_domain, tmp_path):
    marker = f"overload-hog-{uuid.uuid4().hex}"
    port = free_port()
    env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "ROS_DOMAIN_ID": str(ros_domain)}
    out_path, err_path = tmp_path / "summary.json", tmp_path / "demo.stderr"
    hogs: list[subprocess.Popen] = []
    probe = None
    try:
        start_hogs(marker, hogs)
        hog_cpu0 = [cpu_seconds(h.pid) for h in hogs]
        probe = Probe(ros_domain)
        t0 = time.monotonic()
        with open(out_path, "w") as out, open(err_path, "w") as err:
            proc = subprocess.Popen([str(BIN / "train-advisory"), "demo", "--rate", "10", "--json",
                                     "--port", str(port)], stdout=out, stderr=err, env=env)
            try:
                while proc.poll() is None and time.monotonic() - t0 < DEMO_TIMEOUT_S:
                    probe.executor.spin_once(timeout_sec=0.2)
            finally:
                if proc.poll() is None:        # timed out: the supervisor stops its nodes on SIGINT
                    proc.send_signal(signal.SIGINT)
                    try:
                        proc.wait(timeout=30)
                    except subprocess.TimeoutExpired:
                        proc.kill()
                        proc.wait()
        wall_s = time.monotonic() - t0
        for _ in range(10):                    # what was published just before the end
            probe.executor.spin_once(timeout_sec=0.05)
        # the load was there the whole demo: every hog still running, and each got its share
        assert all(h.poll() is None for h in hogs), "a hog died during the demo"
        hog_share = [(cpu_seconds(h.pid) - c0) / wall_s for h, c0 in zip(hogs, hog_cpu0)]
    finally:
        if probe is not None:
            probe.close()
        for h in hogs:
            try:
                os.killpg(h.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            h.wait(timeout=10)
    left = processes_with(marker) + processes_with(f"port:={port}")    # the listing: no hog, no node left
    assert left == [], left

    err = err_path.read_text()
    out = out_path.read_text()
    assert proc.returncode == 0, f"demo exited {proc.returncode} after {wall_s:.0f} s\n{out[-2000:]}{err[-4000:]}"
    assert min(hog_share) > 0.25, f"the hogs did not get a core's share each: {hog_share}"
    summary = json.loads(out)
    # on time, at the stop, never over the limit: the demo's own tolerances
    assert abs(summary["arrival_time_error_s"]) <= 10.0, summary
    assert abs(summary["final_position_error_m"]) <= 15.0, summary
    assert summary["max_overspeed_mps"] <= Tolerances().overspeed_mps + demo.CLOSED_LOOP_MARGIN.overspeed_mps, summary
    assert summary["arrived_within_tolerances"] is True and summary["problems"] == [], summary

    # the replanner's log: one line per installed plan
    installed = [m.groupdict() for m in map(PLAN_LINE.search, err.splitlines()) if m]
    assert installed and installed[0]["reason"] == "no plan", err[-4000:]
    ids = [p["id"] for p in installed]
    assert len(set(ids)) == len(ids), "a plan id was installed twice"
    # a plan over its budget was installed only where there was none to keep (the first plan)
    over_installed = [p for p in installed if p["status"] == "degraded" and OVER_BUDGET.search(p["why"] or "")]
    assert all(p["reason"] == "no plan" for p in over_installed), over_installed
    warned = [line.split("[replanner]: ", 1)[1] for line in err.splitlines() if "[replanner]: " in line
              and line.startswith("[WARN]")]
    over_warned = [line for line in warned if OVER_BUDGET.search(line)]
    # the probe: nothing published that the log did not install, and each degraded replan (over
    # budget or not) after the first plan published the plan that was there, unchanged
    published = [p for p in probe.plans if p.plan_id]
    assert published and {p.plan_id for p in published} <= set(ids), {p.plan_id for p in published} - set(ids)
    assert published[-1].plan_id == ids[-1], "the probe did not get the last installed plan"
    kept = kept_after_degraded(probe.plans)
    over_kept = sum(n for reason, n in kept.items() if OVER_BUDGET.search(reason))
    assert over_kept >= len(over_warned), (kept, over_warned)     # a WARN line per replan not installed
    walls = sorted(p.replan_wall_s for p in published[1:])         # the replans after the first plan

    figures = {
        "wall_s": round(wall_s, 1), "hogs": HOGS, "hog_cpu_share": [round(s, 2) for s in hog_share],
        "arrival_time_error_s": round(summary["arrival_time_error_s"], 2),
        "final_position_error_m": round(summary["final_position_error_m"], 2),
        "max_overspeed_mps": summary["max_overspeed_mps"],
        "saving_pct": round(summary["saving_pct"], 2), "planned_saving_pct": round(summary["planned_saving_pct"], 2),
        "execution_loss_pct": round(summary["execution_loss_pct"], 2),
        "plans_installed": len(installed), "installed_degraded": sum(p["status"] == "degraded" for p in installed),
        "over_budget_installed_first_plan": len(over_installed), "over_budget_kept": over_kept,
        "over_budget_warn_lines": len(over_warned), "degraded_kept": dict(kept),
        "first_plan_wall_s": round(published[0].replan_wall_s, 2),
        "replan_wall_p95_s": round(walls[int(0.95 * (len(walls) - 1))], 3) if walls else None,
        "replan_wall_max_s": round(walls[-1], 3) if walls else None,
        "replanner_warnings": sorted(set(warned)),
        **{k: probe.replanner.get(k) for k in ("replans_ok", "replans_degraded", "replans_infeasible")},
    }
    print("overload:", json.dumps(figures))     # shown with -rA or -s: the figures of the run

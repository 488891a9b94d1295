"""A replanner on an empty compile cache (a source changed and the set-up was not rerun) compiles
before it is ready: /diagnostics says "preparing" meanwhile and no plan goes out; once ready it
reports what it compiled and plans."""

import subprocess
import time

import pytest

rclpy = pytest.importorskip("rclpy")
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from ros_support import BIN, PARAMS, Probe, env_for  # noqa: E402
from train_advisory_msgs.msg import AdvisoryPlan, TrainState  # noqa: E402

from train_advisory.ros.common import LATCHED, STREAM, to_stamp  # noqa: E402

REPLANNER = "train_advisory/replanner"


def test_a_replanner_on_an_empty_cache_says_preparing_plans_nothing_until_ready_then_plans(ros_domain, tmp_path):
    env = {**env_for(ros_domain), "NUMBA_CACHE_DIR": str(tmp_path / "empty-cache")}
    proc = subprocess.Popen([str(BIN / "train-advisory-replanner"), "--ros-args", "--params-file", PARAMS,
                             "-p", "use_sim_time:=false"], env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    probe = Probe(ros_domain)
    seen = []      # (wall time, ready, message, compiled_at_start)
    plans = []     # (wall time, plan)
    try:
        def on_diag(msg):
            for s in msg.status:
                if s.name == REPLANNER:
                    kv = {v.key: v.value for v in s.values}
                    seen.append((time.monotonic(), kv.get("ready"), s.message, kv.get("compiled_at_start")))

        probe.node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, STREAM)
        probe.node.create_subscription(AdvisoryPlan, "/advisory/plan", lambda m: plans.append((time.monotonic(), m)),
                                       LATCHED)
        pub = probe.node.create_publisher(TrainState, "/train/state", STREAM)

        def standing_at_the_origin():   # a train waiting to depart: a first plan is due once ready
            msg = TrainState(position_m=51_900.0, speed_mps=0.0)
            msg.header.stamp = to_stamp(time.time())
            pub.publish(msg)
            return False

        assert probe.spin_until(lambda: standing_at_the_origin() or any(r == "false" for _, r, _, _ in seen), 60), seen
        assert probe.spin_until(lambda: standing_at_the_origin() or any(r == "true" for _, r, _, _ in seen), 400), \
            seen[-3:]
        ready_at = next(t for t, r, _, _ in seen if r == "true")
        preparing = [m for _, r, m, _ in seen if r == "false"]
        assert preparing and all(m.startswith("preparing") for m in preparing), preparing
        compiled = int(next(c for _, r, _, c in seen if r == "true"))
        assert compiled > 0                                  # the cache was empty: it compiled first
        assert probe.spin_until(lambda: standing_at_the_origin() or bool(plans), 120), "no plan after ready"
        assert all(t >= ready_at - 1.0 for t, _ in plans)    # nothing planned while it compiled
    finally:
        proc.terminate()
        try:
            _, err = proc.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            _, err = proc.communicate()
        probe.close()
    assert "functions compiled" in err and "after ready" not in err, err[-3000:]

"""Clock faults over DDS: the ROS clock (``/clock``) jumping back (a bag replayed in a loop) and
forward, and the system clock stepping by an hour under a replanner without simulated time
(libfaketime). The replanner must not wedge (states refused for ever, a timer waiting an hour), must
not install a plan made on the old clock, says what happened on ``/diagnostics`` and plans again
on the new clock."""

import os
import shutil
import subprocess
import time
from pathlib import Path

import pytest

rclpy = pytest.importorskip("rclpy")
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from ros_support import BIN, PARAMS, Probe, env_for  # noqa: E402
from rosgraph_msgs.msg import Clock as ClockMsg  # noqa: E402
from train_advisory_msgs.msg import Advice, AdvisoryPlan, TrainState  # noqa: E402

from train_advisory.ros.common import LATCHED, STREAM, to_stamp  # noqa: E402

REPLANNER = "train_advisory/replanner"
ORIGIN_M = 51_900.0       # the default journey's platform (departure 0 s, 1140 s scheduled)
LIBFAKETIME = next((p for p in ("/usr/lib/x86_64-linux-gnu/faketime/libfaketime.so.1",
                                "/usr/lib/aarch64-linux-gnu/faketime/libfaketime.so.1",
                                "/usr/lib/faketime/libfaketime.so.1") if os.path.exists(p)), None)


class Watch:
    """What the replanner publishes, as the test sees it."""

    def __init__(self, probe: Probe):
        self.plans: list[AdvisoryPlan] = []
        self.advice: list[Advice] = []
        self.diag: list[dict] = []
        probe.node.create_subscription(AdvisoryPlan, "/advisory/plan", self.plans.append, LATCHED)
        probe.node.create_subscription(Advice, "/advisory/advice", self.advice.append, STREAM)
        probe.node.create_subscription(DiagnosticArray, "/diagnostics", self.on_diag, STREAM)

    def on_diag(self, msg: DiagnosticArray):
        for s in msg.status:
            if s.name == REPLANNER:
                self.diag.append({"message": s.message, **{v.key: v.value for v in s.values}})

    def plan_from(self, earliest_s: float, latest_s: float, statuses, after: int = 0) -> AdvisoryPlan | None:
        """The latest plan received after the first ``after`` planned from that clock span."""
        return next((p for p in reversed(self.plans[after:]) if p.status in statuses and p.u
                     and earliest_s <= p.planned_from_time_s <= latest_s), None)

    def jumps(self) -> int:
        return int(self.diag[-1].get("clock_jumps", "0")) if self.diag else 0


def start_replanner(domain: int, *extra: str, env=None) -> subprocess.Popen:
    return subprocess.Popen([str(BIN / "train-advisory-replanner"), "--ros-args", "--params-file", PARAMS,
                             *(a for p in extra for a in ("-p", p))], env=env or env_for(domain),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def stop(proc: subprocess.Popen) -> str:
    proc.terminate()
    try:
        _, err = proc.communicate(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate()
    return err


def test_the_ros_clock_jumping_back_and_forward_never_wedges_the_replanner_nor_installs_an_old_plan(ros_domain):
    proc = start_replanner(ros_domain, "use_sim_time:=true", "departure_time_s:=0.0", "stale_after_s:=3.0")
    probe = Probe(ros_domain)
    clock = {"t": 0.0, "step": 1.0}   # clock s per 0.05 s of wall time (x20)
    try:
        watch = Watch(probe)
        pub_clock = probe.node.create_publisher(ClockMsg, "/clock", 10)
        pub_state = probe.node.create_publisher(TrainState, "/train/state", STREAM)

        def world():   # simulated time once planned: the clock and a train standing at the platform
            if watch.plans:
                clock["t"] += clock["step"]
            stamp = to_stamp(clock["t"])
            pub_clock.publish(ClockMsg(clock=stamp))
            msg = TrainState(position_m=ORIGIN_M, speed_mps=0.0)
            msg.header.stamp = stamp
            pub_state.publish(msg)

        probe.node.create_timer(0.05, world)
        ok = (AdvisoryPlan.STATUS_OK,)
        assert probe.spin_until(lambda: watch.plan_from(0.0, 1e9, ok) is not None, 120), watch.diag[-1:]
        first = watch.plan_from(0.0, 1e9, ok)
        assert probe.spin_until(lambda: clock["t"] > 300.0, 60)

        # a bag replayed in a loop: the clock goes back to 5 s (and runs at x2 now); the next plan is
        # made on the new clock (the train stands at the platform past its departure: late by now)
        clock["t"], clock["step"] = 5.0, 0.1
        back_at = len(watch.plans)
        planned = (AdvisoryPlan.STATUS_OK, AdvisoryPlan.STATUS_INFEASIBLE)
        assert probe.spin_until(lambda: watch.plan_from(5.0, 250.0, planned, after=back_at) is not None, 100), \
            ([(p.status, p.planned_from_time_s, p.status_reason) for p in watch.plans[-3:]], watch.diag[-1:])
        assert watch.plan_from(5.0, 250.0, planned, after=back_at).plan_id != first.plan_id
        assert probe.spin_until(lambda: watch.jumps() == 1, 10), watch.diag[-1:]
        assert "/clock jumped back" in watch.diag[-1]["last_clock_jump"], watch.diag[-1]
        # the states on the new clock are taken (not refused as going back in time)
        assert probe.spin_until(lambda: float(watch.diag[-1]["state_age_s"]) < 3.0, 10), watch.diag[-1]
        # the display was told why, and no plan made on the old clock went out after the replanner
        # knew of the jump (its first plan message saying so; a replan installed between the test's
        # step of the clock and the next /clock the replanner reads was made before the jump)
        told = next((k for k in range(back_at, len(watch.plans)) if "jumped back" in watch.plans[k].status_reason),
                    None)
        assert told is not None, [p.status_reason for p in watch.plans[back_at:]]
        after, before = watch.plans[told:], {p.plan_id for p in watch.plans[:told]}
        assert all(p.planned_from_time_s < 250.0 or p.plan_id in before for p in after), \
            [(p.plan_id, p.planned_from_time_s) for p in after]
        n = len(watch.advice)
        assert probe.spin_until(lambda: len(watch.advice) > n + 4 and watch.advice[-1].status in
                                (Advice.STATUS_OK, Advice.STATUS_INFEASIBLE), 20), [a.status for a in watch.advice[-5:]]

        # and forward by an hour, past the scheduled arrival: the fastest plan on the new clock
        clock["t"] = 3_700.0
        forward_at = len(watch.plans)
        late = (AdvisoryPlan.STATUS_INFEASIBLE, AdvisoryPlan.STATUS_OK)
        assert probe.spin_until(lambda: watch.plan_from(3_700.0, 3_760.0, late, forward_at) is not None, 60), \
            ([(p.status, p.planned_from_time_s, p.status_reason) for p in watch.plans[-3:]], watch.diag[-1:])
        assert watch.plan_from(3_700.0, 3_760.0, late, forward_at).status == AdvisoryPlan.STATUS_INFEASIBLE
        assert probe.spin_until(lambda: watch.jumps() == 2, 10), watch.diag[-1:]
        assert "jumped forward" in watch.diag[-1]["last_clock_jump"]
        assert probe.spin_until(lambda: watch.advice[-1].status == Advice.STATUS_INFEASIBLE, 20)
        assert proc.poll() is None
    finally:
        probe.close()
        err = stop(proc)
    assert "/clock jumped back by" in err and "/clock jumped forward by" in err, err[-2000:]


@pytest.mark.skipif(LIBFAKETIME is None, reason="libfaketime is not installed (apt-get install libfaketime; "
                                                "scripts/test.sh installs it when run as root)")
def test_the_system_clock_stepping_an_hour_either_way_never_wedges_a_replanner_on_wall_time(ros_domain, tmp_path):
    offset_file = tmp_path / "faketime"
    offset_file.write_text("+0\n")
    env = {**env_for(ros_domain), "LD_PRELOAD": LIBFAKETIME, "FAKETIME_TIMESTAMP_FILE": str(offset_file),
           "FAKETIME_CACHE_DURATION": "1", "FAKETIME_DONT_FAKE_MONOTONIC": "1"}
    start = time.time()
    proc = start_replanner(ros_domain, "use_sim_time:=false", f"departure_time_s:={start + 10.0}", env=env)
    probe = Probe(ros_domain)
    step = {"s": 0.0}    # the replanner's system clock: ours + step (the state source steps with it)
    try:
        watch = Watch(probe)
        pub_state = probe.node.create_publisher(TrainState, "/train/state", STREAM)

        def standing_at_the_platform():
            msg = TrainState(position_m=ORIGIN_M, speed_mps=0.0)
            msg.header.stamp = to_stamp(time.time() + step["s"])
            pub_state.publish(msg)

        probe.node.create_timer(0.1, standing_at_the_platform)
        ok = (AdvisoryPlan.STATUS_OK,)
        assert probe.spin_until(lambda: watch.plan_from(start, start + 600, ok) is not None, 120), watch.diag[-1:]

        def stepped(seconds: float, jumps: int, way: str, statuses):
            step["s"] = seconds
            offset_file.write_text(f"{seconds:+.0f}\n")
            now = time.time() + seconds
            assert probe.spin_until(lambda: watch.jumps() == jumps, 30), watch.diag[-1:]
            assert f"the system clock jumped {way} by" in watch.diag[-1]["last_clock_jump"], watch.diag[-1]
            at = len(watch.plans)
            assert probe.spin_until(lambda: watch.plan_from(now - 5.0, now + 60.0, statuses, at) is not None, 60), \
                [(p.status, p.planned_from_time_s - now, p.status_reason) for p in watch.plans[-3:]]
            n = len(watch.advice)   # the advice keeps coming (its timer is on the steady clock)
            assert probe.spin_until(lambda: len(watch.advice) > n + 4, 10)

        stepped(3600.0, 1, "forward", (AdvisoryPlan.STATUS_INFEASIBLE,))   # an hour past the arrival
        # and back (the train has stood at the platform since: on time or, on a slow machine, late)
        stepped(0.0, 2, "back", (AdvisoryPlan.STATUS_OK, AdvisoryPlan.STATUS_INFEASIBLE))
        assert proc.poll() is None
    finally:
        probe.close()
        err = stop(proc)
    assert "the system clock jumped forward by" in err and "the system clock jumped back by" in err, err[-2000:]


def test_libfaketime_is_installed_where_the_suite_installs_packages():
    """scripts/test.sh installs libfaketime beside Chromium: the system-clock test must not be
    skipped in CI by an install step that only one machine has."""
    script = (Path(__file__).parents[2] / "scripts" / "test.sh").read_text()
    assert "libfaketime" in script
    if os.environ.get("CI") and shutil.which("apt-get") and os.getuid() == 0:
        assert LIBFAKETIME is not None, "scripts/test.sh should have installed libfaketime"

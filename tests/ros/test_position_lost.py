"""A lost position source: train states stop while the clock runs. Over DDS, with /clock from its
own node (not the states' publisher), the replanner's advice turns STALE within stale_after_s of
the last state's stamp and its diagnostics say the train state is stale; both recover once states
come back. The driver display says so plainly, blanks the action, and clears
when OK advice returns (Chromium through the rosbridge endpoint)."""

import signal
import subprocess
import threading
import time

import pytest

rclpy = pytest.importorskip("rclpy")
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import QoSProfile  # noqa: E402
from ros_support import BIN, PARAMS, Probe, env_for, start_bridge  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from std_msgs.msg import Header  # noqa: E402
from train_advisory_msgs.msg import Advice, AdvisoryPlan, TrainState  # noqa: E402

from train_advisory.ros.common import LATCHED, STREAM, stamp_s, to_stamp  # noqa: E402

REPLANNER = "train_advisory/replanner"
ORIGIN = 51_900.0            # the default journey's origin (chainage)
STALE_AFTER_S = 5.0          # clock s
ADVICE_PERIOD_S = 0.5        # clock s
CLOCK_STEP_S, CLOCK_PERIOD_S = 0.5, 0.05   # the clock runs at x10
STATE_PERIOD_S = 0.5         # clock s between train states
CLOCK_START_S = 1000.0
DEPARTURE_S = 100_000.0      # the train waits at the origin: its first plan departs then (feasible)


class ClockSource(Probe):
    """/clock from its own context and node, advancing CLOCK_STEP_S every CLOCK_PERIOD_S of wall
    time in its own thread, whatever the rest of the test does."""

    def __init__(self, domain: int, start_s: float):
        super().__init__(domain, "test_clock")
        self.now_s = start_s
        pub = self.node.create_publisher(Clock, "/clock", QoSProfile(depth=10))

        def tick():
            self.now_s += CLOCK_STEP_S
            pub.publish(Clock(clock=to_stamp(self.now_s)))

        self.node.create_timer(CLOCK_PERIOD_S, tick)   # on the wall clock
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self):
        while not self.stop.is_set():
            self.executor.spin_once(timeout_sec=0.05)

    def close(self):
        self.stop.set()
        self.thread.join(timeout=5)
        super().close()


def replanner_status(msg: DiagnosticArray):
    return next((s for s in msg.status if s.name == REPLANNER), None)


def test_advice_turns_stale_when_states_stop_while_the_clock_runs_and_recovers_when_they_return(ros_domain):
    clock = ClockSource(ros_domain, CLOCK_START_S)
    # no replans but the first (no drift, no period): the advice's status is the first plan's or STALE;
    # a train waiting at the origin for a departure ahead (its first plan is feasible, and has time
    # enough not to end over its budget on a loaded machine: 4 s was not, once, at 4.43 s)
    node = subprocess.Popen([str(BIN / "train-advisory-replanner"), "--ros-args", "--params-file", PARAMS,
                             "-p", "use_sim_time:=true", "-p", f"stale_after_s:={STALE_AFTER_S}",
                             "-p", f"advice_period_s:={ADVICE_PERIOD_S}", "-p", "replan_period_s:=3600.0",
                             "-p", "drift_time_s:=1.0e6", "-p", "drift_speed_mps:=1.0e6",
                             "-p", f"departure_time_s:={DEPARTURE_S}", "-p", "initial_budget_s:=10.0"],
                            env=env_for(ros_domain), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    probe = Probe(ros_domain)       # listens to the replanner
    train = rclpy.create_node("test_train", context=probe.ctx,
                              parameter_overrides=[Parameter("use_sim_time", value=True)])
    probe.executor.add_node(train)   # the train: its own node, its clock from /clock
    try:
        advice, diags, plans = [], [], []
        probe.node.create_subscription(Advice, "/advisory/advice", advice.append, STREAM)
        probe.node.create_subscription(DiagnosticArray, "/diagnostics", diags.append, STREAM)
        probe.node.create_subscription(AdvisoryPlan, "/advisory/plan", plans.append, LATCHED)
        pub = train.create_publisher(TrainState, "/train/state", STREAM)
        sending, sent = [True], []       # sent: the stamps of the states published (clock s)

        def send_state():
            now = train.get_clock().now()
            if not sending[0] or now.nanoseconds == 0:
                return
            msg = TrainState(position_m=ORIGIN, speed_mps=0.0)
            msg.header.stamp = now.to_msg()
            pub.publish(msg)
            sent.append(stamp_s(msg.header.stamp))

        train.create_timer(STATE_PERIOD_S, send_state)   # on the train's (ROS) clock

        def since(msgs, t0):
            return [m for m in msgs if stamp_s(m.header.stamp) > t0]

        # a plan, and OK advice for a train standing at the origin
        assert probe.spin_until(lambda: any(p.status == AdvisoryPlan.STATUS_OK for p in plans), 90), \
            ([p.status for p in plans], node.poll())
        started = time.monotonic()
        assert probe.spin_until(lambda: len([a for a in advice[-4:] if a.status == Advice.STATUS_OK]) == 4, 15), \
            [a.status for a in advice[-10:]]
        assert sent and clock.now_s > CLOCK_START_S

        # the position source is lost; the clock runs on
        sending[0] = False
        probe.spin_until(lambda: False, 0.2)      # any state in flight arrives
        last = sent[-1]
        assert probe.spin_until(lambda: len([a for a in since(advice, last) if a.status == Advice.STATUS_STALE]) >= 4,
                                10), [(stamp_s(a.header.stamp) - last, a.status) for a in since(advice, last)]
        after = since(advice, last)
        first_stale = next(stamp_s(a.header.stamp) for a in after if a.status == Advice.STATUS_STALE)
        # within stale_after_s, give or take one advice period and one clock step, of clock time
        assert STALE_AFTER_S < first_stale - last <= STALE_AFTER_S + ADVICE_PERIOD_S + CLOCK_STEP_S, \
            [(stamp_s(a.header.stamp) - last, a.status) for a in after]
        fresh = [a for a in after if stamp_s(a.header.stamp) - last <= STALE_AFTER_S]
        assert len(fresh) >= 5 and all(a.status == Advice.STATUS_OK for a in fresh), \
            [(stamp_s(a.header.stamp) - last, a.status) for a in fresh]   # not before its time
        stale = [a for a in after if stamp_s(a.header.stamp) > first_stale]
        assert all(a.status == Advice.STATUS_STALE for a in stale), [a.status for a in stale]   # and it stays
        # the advice timer runs on without states: stale advice keeps coming, its stamps advancing
        stamps = [stamp_s(a.header.stamp) for a in after]
        assert stamps == sorted(stamps) and stamps[-1] - first_stale >= 3 * ADVICE_PERIOD_S, stamps
        assert all(a.position_m == pytest.approx(ORIGIN) for a in after)   # the last known position

        def stale_diagnostics():
            s = [replanner_status(d) for d in since(diags, last + STALE_AFTER_S)]
            return [x for x in s if x is not None and "train state stale" in x.message]

        assert probe.spin_until(lambda: bool(stale_diagnostics()), 5), \
            [replanner_status(d).message for d in diags[-3:]]
        status = stale_diagnostics()[-1]
        kv = {v.key: v.value for v in status.values}
        assert status.level == DiagnosticStatus.WARN and float(kv["state_age_s"]) > STALE_AFTER_S, (status, kv)
        assert kv["plan_status"] == "ok", kv        # the plan is kept: only the position is missing

        # states come back: advice OK again, and the diagnostics recover
        sending[0] = True
        assert probe.spin_until(lambda: len(sent) > 0 and sent[-1] > last, 5)
        back = sent[-1]
        assert probe.spin_until(lambda: any(a.status == Advice.STATUS_OK for a in since(advice, back)), 10), \
            [a.status for a in since(advice, back)]
        first_ok = next(stamp_s(a.header.stamp) for a in since(advice, back) if a.status == Advice.STATUS_OK)
        probe.spin_until(lambda: False, 1.0)      # a wall second more of advice (10 clock s)
        later = since(advice, first_ok)
        assert len(later) >= 5 and all(a.status == Advice.STATUS_OK for a in later), [a.status for a in later]

        def recovered():
            s = [replanner_status(d) for d in since(diags, first_ok)]
            return [x for x in s if x is not None]

        assert probe.spin_until(lambda: bool(recovered()), 5), [replanner_status(d).message for d in diags[-3:]]
        status = recovered()[-1]
        kv = {v.key: v.value for v in status.values}
        assert status.level == DiagnosticStatus.OK and "stale" not in status.message, status
        assert float(kv["state_age_s"]) <= STALE_AFTER_S, kv
        assert time.monotonic() - started < 30    # short once the replanner is ready
        assert node.poll() is None
    finally:
        probe.close()
        clock.close()
        node.send_signal(signal.SIGINT)
        out = node.communicate(timeout=30)[0]
        print(out[-5000:])     # the replanner's log, shown when the test fails
    assert node.returncode == 0, out[-3000:]


def test_the_display_says_the_train_position_is_missing_pauses_the_advice_and_clears_when_ok_returns(
        ros_domain, tmp_path):
    from browser import Chromium, free_port

    port = free_port()
    bridge = start_bridge(port, ros_domain)
    probe = Probe(ros_domain)
    browser = None
    try:
        pub = probe.node.create_publisher(Advice, "/advisory/advice", STREAM)
        pub_diag = probe.node.create_publisher(DiagnosticArray, "/diagnostics", STREAM)
        browser = Chromium(tmp_path)
        browser.call("Page.navigate", url=f"http://127.0.0.1:{port}/")

        def view() -> dict:
            return {k: browser.evaluate(f"document.getElementById('{k}').{attr}") for k, attr in
                    (("banner", "textContent"), ("action", "textContent"), ("plan-status", "textContent"),
                     ("next", "textContent"))} | \
                {"cls": browser.evaluate("document.getElementById('banner').className")}

        def shows(status: int, t: float, done, age_s: str | None = None, timeout_s: float = 45.0) -> dict:
            """Publish advice (and the replanner's diagnostics with state_age_s) stamped t until done(view)."""
            deadline = time.monotonic() + timeout_s
            v = {}
            while time.monotonic() < deadline:
                if age_s is not None:
                    pub_diag.publish(DiagnosticArray(header=Header(stamp=to_stamp(t)), status=[DiagnosticStatus(
                        level=DiagnosticStatus.WARN, name=REPLANNER, message="train state stale",
                        values=[KeyValue(key="plan_status", value="ok"), KeyValue(key="state_age_s", value=age_s),
                                KeyValue(key="ready", value="true")])]))
                a = Advice(plan_id="p1", status=status, action="coast", u=-0.1, position_m=ORIGIN, speed_mps=50.0,
                           target_speed_mps=50.0, time_ahead_s=0.0, next_action="brake",
                           next_action_distance_m=3000.0)
                a.header.stamp = to_stamp(t + 0.4)
                pub.publish(a)
                probe.executor.spin_once(timeout_sec=0.25)
                v = view()
                if done(v):
                    return v
            return v

        v = shows(Advice.STATUS_OK, 1000.0, lambda v: v["action"] == "COAST")
        assert v["action"] == "COAST" and v["plan-status"] == "PLAN OK" and "hidden" in v["cls"], v
        assert v["next"] == "then BRAKE in 3.0 km", v
        # stale advice before any diagnostics: the position is missing, for how long unknown
        v = shows(Advice.STATUS_STALE, 1006.0, lambda v: "hidden" not in v["cls"])
        assert v["banner"] == "No train position — advice paused", v
        assert "stale" in v["cls"] and v["plan-status"] == "PLAN STALE", v
        assert v["action"] == "—" and v["next"] == "", v     # not the last position's action
        # with the replanner's diagnostics: the last state was 12 s before, at 1000 s
        v = shows(Advice.STATUS_STALE, 1012.0, lambda v: "for" in v["banner"], age_s="12.00")
        assert v["banner"] == "No train position for 12 s — advice paused", v
        assert v["action"] == "—", v
        # states back: OK advice clears the banner and shows the action again
        v = shows(Advice.STATUS_OK, 1013.0, lambda v: "hidden" in v["cls"], age_s="0.10")
        assert "hidden" in v["cls"] and v["action"] == "COAST" and v["plan-status"] == "PLAN OK", v
        assert v["next"] == "then BRAKE in 3.0 km", v
        # advice that stops coming (the replanner gone): paused too, and said so
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and "hidden" in view()["cls"]:
            time.sleep(0.2)
        v = view()
        assert "stale" in v["cls"] and v["action"] == "—", v
        assert v["banner"].startswith("No advice for ") and v["banner"].endswith(" s — advice paused"), v
        v = shows(Advice.STATUS_OK, 1020.0, lambda v: "hidden" in v["cls"], age_s="0.10")
        assert "hidden" in v["cls"] and v["action"] == "COAST", v
    finally:
        if browser is not None:
            browser.close()
        probe.close()
        bridge.terminate()
        bridge.communicate(timeout=30)

"""The constraints of a real line through the running stack, over real DDS between processes: a
replanner and a simulated train on a line with a neutral section just after the departure and a
journey with a passing window. The advice tells the driver to coast through the neutral section
before the train reaches it and the command there is 0; the next passing window is in the advice
and the plan passes inside it; low-adhesion stretches arriving on /journey are planned at once."""

from __future__ import annotations

import signal
import subprocess
import threading
import time

import numpy as np
import pytest
import yaml

rclpy = pytest.importorskip("rclpy")
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from ros_support import BIN, PARAMS, Probe, env_for  # noqa: E402
from train_advisory_msgs.msg import Advice, AdvisoryPlan, Journey  # noqa: E402

from train_advisory.io import resources as bundled  # noqa: E402
from train_advisory.io.config_files import load_line, load_train  # noqa: E402
from train_advisory.planning.minimum_time import minimum_time_run  # noqa: E402
from train_advisory.ros.common import LATCHED, STREAM  # noqa: E402
from train_advisory.sim.simulator import Simulator  # noqa: E402

NEUTRAL = (53_000.0, 53_300.0)
WINDOW_M = 62_000.0


def _values(diags) -> dict:
    for msg in reversed(diags):
        for s in msg.status:
            if s.name == "train_advisory/replanner":
                return {kv.key: kv.value for kv in s.values}
    return {}


def test_neutral_section_window_and_adhesion_in_the_stack(ros_domain, tmp_path):
    data = yaml.safe_load(bundled.line_path("lgv_rhin_rhone_est").read_text())
    line_file = tmp_path / "line.yaml"
    line_file.write_text(yaml.safe_dump({**data, "neutral_sections": [list(NEUTRAL)]}))
    line = load_line(line_file)
    fastest = minimum_time_run(Simulator(line, load_train(bundled.train_path("tgv_dasye"))), 51_900.0, 131_000.0)
    t_fast = float(np.interp(WINDOW_M, fastest.trajectory.position_m, fastest.trajectory.t_s))
    window = {"position_m": WINDOW_M, "earliest_s": round(t_fast) + 15, "latest_s": round(t_fast) + 45}
    journey_data = yaml.safe_load(bundled.journey_path().read_text())
    journey_file = tmp_path / "journey.yaml"
    # a restriction and a low-adhesion stretch in the journey file too (the replanner reads them at its start)
    journey_file.write_text(yaml.safe_dump({**journey_data, "passing_windows": [window],
                                            "temporary_speed_restrictions": [
                                                {"start_m": 100_000, "end_m": 102_000, "limit_kmh": 250}],
                                            "low_adhesion": [{"start_m": 125_000, "end_m": 128_000, "adhesion": 0.1}]}))
    common = ["--ros-args", "--params-file", PARAMS, "-p", f"journey_file:={journey_file}",
              "-p", f"line_file:={line_file}"]
    config = {"nodes": [
        {"name": "replanner", "command": ["train-advisory-replanner", *common]},
        {"name": "simulated_train", "command": ["train-advisory-simulated-train", *common, "-p", "rate:=4.0"],
         "restart": False},
    ]}
    cfg = tmp_path / "stack.yaml"
    cfg.write_text(yaml.safe_dump(config))
    stack = subprocess.Popen([str(BIN / "train-advisory"), "stack", "--config", str(cfg)], stdout=subprocess.PIPE,
                             stderr=subprocess.STDOUT, text=True, env=env_for(ros_domain))
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(iter(stack.stdout.readline, "")), daemon=True)
    reader.start()
    probe = Probe(ros_domain)
    try:
        advice, plans, diags = [], [], []
        probe.node.create_subscription(Advice, "/advisory/advice", advice.append, STREAM)
        probe.node.create_subscription(AdvisoryPlan, "/advisory/plan", plans.append, LATCHED)
        probe.node.create_subscription(DiagnosticArray, "/diagnostics", diags.append, STREAM)
        assert probe.spin_until(lambda: any(a.position_m > NEUTRAL[1] + 400.0 for a in advice), 240), \
            "".join(lines)[-3000:]
        told = [a for a in advice if "coast through the neutral section at km 53.0" in a.notice]
        assert told and min(a.position_m for a in told) < NEUTRAL[0] - 200.0     # told before it
        inside = [a for a in advice if NEUTRAL[0] + 50.0 < a.position_m < NEUTRAL[1] and a.status == Advice.STATUS_OK]
        assert inside and all(a.action == "coast" and a.u == 0.0 for a in inside)
        # the passing window ahead, and the plan through it
        ahead = [a for a in advice if a.position_m < WINDOW_M and a.status == Advice.STATUS_OK]
        assert ahead and all(a.next_window_position_m == pytest.approx(WINDOW_M) for a in ahead)
        last = ahead[-1]
        assert last.next_window_earliest_s == pytest.approx(window["earliest_s"])
        assert last.next_window_latest_s == pytest.approx(window["latest_s"])
        assert window["earliest_s"] - 1.0 <= last.next_window_planned_s <= window["latest_s"] + 1.0
        # low adhesion on /journey: the same journey, planned again at once on the wetter line
        journey = probe.node.create_publisher(Journey, "/journey", LATCHED)
        assert probe.spin_until(lambda: journey.get_subscription_count() > 0, 30)
        journey.publish(Journey(journey_id="besancon_belfort", line_id="lgv_rhin_rhone_est", train_id="tgv_dasye",
                                origin_m=51_900.0, destination_m=131_000.0, departure_time_s=0.0,
                                scheduled_arrival_time_s=1140.0, timing_point_position_m=[WINDOW_M],
                                timing_point_earliest_s=[float(window["earliest_s"])],
                                timing_point_latest_s=[float(window["latest_s"])],
                                low_adhesion_start_m=[120_000.0], low_adhesion_end_m=[131_000.0],
                                low_adhesion_coefficient=[0.05]))
        assert probe.spin_until(lambda: any("low-adhesion stretches changed (1 in force)" in p.status_reason
                                            for p in plans), 60), [p.status_reason for p in plans[-5:]]
        # a ragged adhesion array is named
        journey.publish(Journey(journey_id="besancon_belfort", line_id="lgv_rhin_rhone_est", train_id="tgv_dasye",
                                origin_m=51_900.0, destination_m=131_000.0, departure_time_s=0.0,
                                scheduled_arrival_time_s=1140.0, low_adhesion_start_m=[120_000.0],
                                low_adhesion_end_m=[], low_adhesion_coefficient=[0.05]))
        assert probe.spin_until(lambda: "low_adhesion_end_m" in _values(diags).get("journey_notice", ""), 30), \
            _values(diags)
    finally:
        probe.close()
        stack.send_signal(signal.SIGINT)
        stack.wait(timeout=30)
        reader.join(timeout=5)


def test_the_display_shows_the_neutral_section_and_the_next_window(ros_domain, tmp_path):
    from browser import Chromium, free_port
    from ros_support import start_bridge

    port = free_port()
    bridge = start_bridge(port, ros_domain)
    probe = Probe(ros_domain)
    browser = None
    try:
        pub_advice = probe.node.create_publisher(Advice, "/advisory/advice", STREAM)
        browser = Chromium(tmp_path)
        browser.call("Page.navigate", url=f"http://127.0.0.1:{port}/")

        def zone(advice: Advice, expect: str, timeout_s: float = 45.0) -> dict:
            view = {}
            deadline = time.monotonic() + timeout_s
            while time.monotonic() < deadline:
                pub_advice.publish(advice)
                probe.executor.spin_once(timeout_sec=0.3)
                view = {"cls": browser.evaluate("document.getElementById('zone').className"),
                        "text": browser.evaluate("document.getElementById('zone').textContent")}
                if expect in view["text"] and "hidden" not in view["cls"]:
                    return view
            return view

        advice = Advice(plan_id="p1", status=Advice.STATUS_OK, action="coast", u=0.0, position_m=69_000.0,
                        speed_mps=80.0, target_speed_mps=80.0,
                        notice="coast through the neutral section at km 70.0",
                        next_window_position_m=95_000.0, next_window_earliest_s=730.0, next_window_latest_s=760.0,
                        next_window_planned_s=745.0)
        advice.header.stamp.sec = 600
        view = zone(advice, "Pass km 95.0")
        assert view["text"] == ("Coast through the neutral section at km 70.0 · Pass km 95.0 in 2 min 10 s to "
                                "2 min 40 s (plan: 2 min 25 s)"), view
        quiet = Advice(plan_id="p1", status=Advice.STATUS_OK, action="hold", u=0.4, position_m=96_000.0,
                       speed_mps=80.0, target_speed_mps=80.0, next_window_position_m=float("nan"),
                       next_window_earliest_s=float("nan"), next_window_latest_s=float("nan"),
                       next_window_planned_s=float("nan"))
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and "hidden" not in browser.evaluate(
                "document.getElementById('zone').className"):
            pub_advice.publish(quiet)
            probe.executor.spin_once(timeout_sec=0.3)
        assert "hidden" in browser.evaluate("document.getElementById('zone').className")
    finally:
        if browser is not None:
            browser.close()
        probe.close()
        bridge.terminate()
        bridge.communicate(timeout=30)

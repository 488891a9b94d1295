"""Temporary speed restrictions and the return direction through the running stack,
over real DDS between processes: a replanner and a simulated train on the return journey
(towards decreasing chainage); a restriction arriving on /journey is planned at
once and the plan obeys it; a journey the other way round is rejected with a reason. The driver
display shows the next restriction, in Chromium through the rosbridge endpoint."""

from __future__ import annotations

import signal
import subprocess
import threading
import time

import pytest
import yaml

rclpy = pytest.importorskip("rclpy")
from browser import Chromium, free_port  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from ros_support import BIN, PARAMS, Probe, env_for, start_bridge  # noqa: E402
from train_advisory_msgs.msg import Advice, AdvisoryPlan, Journey  # noqa: E402

from train_advisory.io import resources as bundled  # noqa: E402
from train_advisory.ros.common import LATCHED, STREAM  # noqa: E402

RETURN = str(bundled.config_dir() / "journeys" / "belfort_besancon.yaml")
TSR = (100_000.0, 104_000.0, 80 / 3.6)       # chainage, some 30 km after the Belfort departure


def _replanner_values(diags) -> dict:
    for msg in reversed(diags):
        for s in msg.status:
            if s.name == "train_advisory/replanner":
                return {kv.key: kv.value for kv in s.values}
    return {}


def test_a_return_run_replans_for_a_restriction_and_rejects_a_journey_the_other_way(ros_domain, tmp_path):
    config = {"nodes": [
        {"name": "replanner", "command": ["train-advisory-replanner", "--ros-args", "--params-file", PARAMS,
                                          "-p", f"journey_file:={RETURN}"]},
        {"name": "simulated_train", "command": ["train-advisory-simulated-train", "--ros-args", "--params-file",
                                                PARAMS, "-p", "rate:=2.0", "-p", f"journey_file:={RETURN}"],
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
        assert probe.spin_until(lambda: any(a.status == Advice.STATUS_OK and a.speed_mps > 1.0 for a in advice),
                                150), "".join(lines)[-3000:]
        first = next(p for p in reversed(plans) if p.status == AdvisoryPlan.STATUS_OK)
        # the plan and the advice are in the line's chainage, decreasing along the run
        assert first.planned_from_position_m > first.destination_m == pytest.approx(51_900.0)
        assert list(first.segment_start_m) == sorted(first.segment_start_m, reverse=True)
        assert len(first.restriction_start_m) == 0
        assert advice[-1].position_m < 131_000.0
        journey = probe.node.create_publisher(Journey, "/journey", LATCHED)
        assert probe.spin_until(lambda: journey.get_subscription_count() > 0, 30)
        journey.publish(Journey(journey_id="belfort_besancon", line_id="lgv_rhin_rhone_est", train_id="tgv_dasye",
                                origin_m=131_000.0, destination_m=51_900.0, departure_time_s=0.0,
                                scheduled_arrival_time_s=1140.0, restriction_start_m=[TSR[0]],
                                restriction_end_m=[TSR[1]], restriction_limit_mps=[TSR[2]]))

        def restricted():
            return next((p for p in reversed(plans) if len(p.restriction_start_m) == 1
                         and p.status in (AdvisoryPlan.STATUS_OK, AdvisoryPlan.STATUS_INFEASIBLE)), None)
        assert probe.spin_until(lambda: restricted() is not None, 90), "".join(lines)[-3000:]
        plan = restricted()
        assert plan.plan_id != first.plan_id
        assert (plan.restriction_start_m[0], plan.restriction_end_m[0]) == pytest.approx(TSR[:2])
        # every segment that overlaps the restriction has it as its limit, and is planned under it
        over = [i for i, (a, b) in enumerate(zip(plan.segment_start_m, plan.segment_end_m))
                if min(a, b) < TSR[1] and max(a, b) > TSR[0]]
        assert over
        for i in over:
            assert plan.speed_limit_mps[i] <= TSR[2] + 1e-9
            assert plan.planned_speed_mps[i] <= TSR[2] + 0.05, (i, plan.planned_speed_mps[i])
        assert plan.max_overspeed_mps <= 0.05
        # the same journey the other way before the train has arrived: rejected, with the reason
        journey.publish(Journey(journey_id="wrong_way", line_id="lgv_rhin_rhone_est", train_id="tgv_dasye",
                                origin_m=51_900.0, destination_m=131_000.0, departure_time_s=0.0,
                                scheduled_arrival_time_s=1140.0))
        assert probe.spin_until(lambda: "wrong_way" in _replanner_values(diags).get("journey_notice", ""), 20), \
            _replanner_values(diags)
        notice = _replanner_values(diags)["journey_notice"]
        assert "runs towards increasing chainage" in notice and "the train towards decreasing" in notice
        assert "taken once the train has arrived" in notice     # (the train is still on its way)
        assert _replanner_values(diags)["journey_id"] == "belfort_besancon"
        # a restriction array of the wrong length is named
        journey.publish(Journey(journey_id="ragged", line_id="lgv_rhin_rhone_est", train_id="tgv_dasye",
                                origin_m=131_000.0, destination_m=51_900.0, departure_time_s=0.0,
                                scheduled_arrival_time_s=1140.0, restriction_start_m=[TSR[0], 90_000.0],
                                restriction_end_m=[TSR[1]], restriction_limit_mps=[TSR[2]]))
        assert probe.spin_until(lambda: "restriction_end_m" in _replanner_values(diags).get("journey_notice", ""),
                                20), _replanner_values(diags)
    finally:
        probe.close()
        stack.send_signal(signal.SIGINT)
        stack.wait(timeout=30)
        reader.join(timeout=5)


def test_the_display_shows_the_next_restriction_ahead_on_a_return_run(ros_domain, tmp_path):
    port = free_port()
    bridge = start_bridge(port, ros_domain)
    probe = Probe(ros_domain)
    browser = None
    try:
        pub_plan = probe.node.create_publisher(AdvisoryPlan, "/advisory/plan", LATCHED)
        pub_advice = probe.node.create_publisher(Advice, "/advisory/advice", STREAM)
        starts = [131_000.0 - 200.0 * i for i in range(20)]
        plan = AdvisoryPlan(plan_id="p1", journey_id="belfort_besancon", status=AdvisoryPlan.STATUS_OK,
                            planned_from_position_m=131_000.0, destination_m=51_900.0,
                            segment_start_m=starts, segment_end_m=[s - 200.0 for s in starts], u=[0.5] * 20,
                            planned_speed_mps=[40.0] * 20, passing_time_s=[10.0 * i for i in range(20)],
                            speed_limit_mps=[80.0] * 20,
                            # one behind the train (already passed), one ahead
                            restriction_start_m=[129_000.0, 120_000.0], restriction_end_m=[130_500.0, 122_500.0],
                            restriction_limit_mps=[30 / 3.6, 80 / 3.6])
        pub_plan.publish(plan)
        browser = Chromium(tmp_path)
        browser.call("Page.navigate", url=f"http://127.0.0.1:{port}/")

        def banner(position_m: float, timeout_s: float = 45.0, expect: str = "") -> dict:
            deadline = time.monotonic() + timeout_s
            view = {}
            while time.monotonic() < deadline:
                pub_advice.publish(Advice(plan_id="p1", status=Advice.STATUS_OK, action="coast", u=0.0,
                                          position_m=position_m, speed_mps=50.0, target_speed_mps=50.0))
                probe.executor.spin_once(timeout_sec=0.3)
                view = {"cls": browser.evaluate("document.getElementById('restriction').className"),
                        "text": browser.evaluate("document.getElementById('restriction').textContent")}
                if expect in view["text"] and "hidden" not in view["cls"]:
                    return view
            return view

        # at chainage 128.0 km the first restriction is behind; the next is met at km 122.5, 5.5 km on
        view = banner(128_000.0, expect="in 5.5 km")
        assert view["text"] == "Speed restriction 80 km/h in 5.5 km (km 122.5–120.0)", view
        view = banner(121_000.0, expect="now")
        assert view["text"] == "Speed restriction 80 km/h now, until km 120.0", view
        assert browser.evaluate("window.dmi.nextRestriction(window.dmi.plan, 119000) === null") is True
    finally:
        if browser is not None:
            browser.close()
        probe.close()
        bridge.terminate()
        bridge.communicate(timeout=30)

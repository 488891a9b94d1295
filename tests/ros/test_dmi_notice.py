"""The driver display shows a journey the replanner rejected, and that the replanner is still
preparing (both from /diagnostics), in Chromium through the rosbridge endpoint (a ROS_DOMAIN_ID of its own)."""

import time

import pytest

rclpy = pytest.importorskip("rclpy")
from browser import Chromium, free_port  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue  # noqa: E402
from ros_support import Probe, start_bridge  # noqa: E402

from train_advisory.ros.common import STREAM  # noqa: E402

NOTICE = "journey 'nan_journey' rejected: origin_m is not finite; journey 'besancon_belfort' kept"


def diagnostics(notice: str, ready: bool = True) -> DiagnosticArray:
    other = DiagnosticStatus(level=DiagnosticStatus.OK, name="train_advisory/recorder", message="recording",
                             values=[KeyValue(key="journey_notice", value="not the replanner's")])
    replanner = DiagnosticStatus(level=DiagnosticStatus.WARN if notice else DiagnosticStatus.OK,
                                 name="train_advisory/replanner", message="plan ok",
                                 values=[KeyValue(key="plan_status", value="ok"),
                                         KeyValue(key="journey_notice", value=notice),
                                         KeyValue(key="ready", value="true" if ready else "false")])
    return DiagnosticArray(status=[other, replanner])


def test_the_display_shows_a_rejected_journey_and_hides_it_once_one_is_taken(ros_domain, tmp_path):
    port = free_port()
    bridge = start_bridge(port, ros_domain)
    probe = Probe(ros_domain)
    browser = None
    try:
        pub = probe.node.create_publisher(DiagnosticArray, "/diagnostics", STREAM)
        browser = Chromium(tmp_path)
        browser.call("Page.navigate", url=f"http://127.0.0.1:{port}/")

        def shown(notice: str, timeout_s: float = 45.0) -> dict:
            deadline = time.monotonic() + timeout_s
            view = {}
            while time.monotonic() < deadline:
                pub.publish(diagnostics(notice))
                probe.executor.spin_once(timeout_sec=0.3)
                view = {"cls": browser.evaluate("document.getElementById('notice').className"),
                        "text": browser.evaluate("document.getElementById('notice').textContent")}
                if ("hidden" not in view["cls"]) == bool(notice):
                    return view
            return view

        view = shown(NOTICE)
        assert "hidden" not in view["cls"], view
        assert view["text"] == "Journey not taken — " + NOTICE[0].upper() + NOTICE[1:]
        view = shown("")
        assert "hidden" in view["cls"] and view["text"] == "", view

        def badge(ready: bool, timeout_s: float = 30.0) -> dict:
            deadline = time.monotonic() + timeout_s
            view = {}
            while time.monotonic() < deadline:
                pub.publish(diagnostics("", ready=ready))
                probe.executor.spin_once(timeout_sec=0.3)
                view = {"badge": browser.evaluate("document.getElementById('plan-status').textContent"),
                        "banner": browser.evaluate("document.getElementById('banner').textContent"),
                        "cls": browser.evaluate("document.getElementById('banner').className")}
                if (view["badge"] == "PREPARING") != ready:
                    return view
            return view

        view = badge(ready=False)      # no plan yet and the replanner preparing its engine
        assert view["badge"] == "PREPARING" and "preparing" in view["cls"], view
        assert view["banner"] == "Preparing the advisory — no advice yet", view
        view = badge(ready=True)
        assert view["badge"] == "NO PLAN" and "hidden" in view["cls"], view
    finally:
        if browser is not None:
            browser.close()
        probe.close()
        bridge.terminate()
        bridge.communicate(timeout=30)

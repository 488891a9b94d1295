"""The rosbridge endpoint: unmodified roslibpy clients, the protocol's error cases, fan-out.

A real bridge process on 127.0.0.1, real DDS on loopback to a test-side node (a ROS_DOMAIN_ID of its own)."""

import contextlib
import json
import subprocess
import threading
import time

import pytest

rclpy = pytest.importorskip("rclpy")
from browser import Chromium, free_port  # noqa: E402
from ros_support import BIN, Probe, env_for, start_bridge  # noqa: E402
from train_advisory_msgs.msg import Advice, Journey  # noqa: E402
from websockets.sync.client import connect  # noqa: E402

from train_advisory.ros.common import LATCHED, STREAM  # noqa: E402


@pytest.fixture(scope="module")
def bridge(module_ros_domain):
    port = free_port()
    proc = start_bridge(port, module_ros_domain, "max_frame_bytes:=4096", "max_messages_per_s:=200.0")
    probe = Probe(module_ros_domain)
    yield {"port": port, "url": f"ws://127.0.0.1:{port}", "probe": probe, "proc": proc}
    probe.close()
    proc.terminate()
    out = proc.communicate(timeout=30)[0]
    assert proc.returncode == 0, out


def advice(i: int) -> Advice:
    return Advice(plan_id="p1", status=Advice.STATUS_OK, action="hold", u=0.25, position_m=1000.0 + i,
                  speed_mps=50.0, target_speed_mps=51.0, time_ahead_s=2.0)


def publish_until(probe, pub, done, timeout_s=30.0, period_s=0.05):
    """Publish advice messages until ``done()`` or the time is up; returns whether done."""
    deadline = time.monotonic() + timeout_s
    i = 0
    while time.monotonic() < deadline:
        pub.publish(advice(i))
        i += 1
        probe.executor.spin_once(timeout_sec=period_s)
        if done():
            return True
    return False


def recv_json(ws, timeout=10.0):
    return json.loads(ws.recv(timeout=timeout))


def test_roslibpy_receives_advice_lists_topics_and_publishes_a_journey(bridge):
    import roslibpy

    probe = bridge["probe"]
    pub = probe.node.create_publisher(Advice, "/advisory/advice", STREAM)
    journeys = []
    probe.node.create_subscription(Journey, "/journey", journeys.append, LATCHED)
    ros = roslibpy.Ros(host="127.0.0.1", port=bridge["port"])
    ros.run(timeout=20)
    try:
        assert ros.is_connected
        got = []
        topic = roslibpy.Topic(ros, "/advisory/advice", "train_advisory_msgs/Advice", throttle_rate=0, queue_length=5)
        topic.subscribe(got.append)
        assert publish_until(probe, pub, lambda: len(got) >= 3)
        assert got[-1]["action"] == "hold" and got[-1]["u"] == pytest.approx(0.25)
        assert got[-1]["header"]["stamp"] == {"sec": 0, "nanosec": 0}
        topics = ros.get_topics()
        assert "/advisory/advice" in topics and "/journey" in topics and "/train/state" in topics
        # an input the bridge allows: a new journey, published by a roslibpy client
        jt = roslibpy.Topic(ros, "/journey", "train_advisory_msgs/Journey")
        jt.publish(roslibpy.Message({"journey_id": "from_roslibpy", "origin_m": 51900.0, "destination_m": 131000.0,
                                     "departure_time_s": 100.0, "scheduled_arrival_time_s": 1240.0}))
        assert probe.spin_until(lambda: bool(journeys), 15)
        assert journeys[-1].journey_id == "from_roslibpy" and journeys[-1].destination_m == 131000.0
        topic.unsubscribe()
    finally:
        ros.close()


@pytest.mark.parametrize("request_text, fragment", [
    ("{not json", "not valid JSON"),
    ('["subscribe"]', "JSON object with a string field 'op'"),
    ('{"op": "fly", "id": "x1"}', "unknown op 'fly'"),
    ('{"op": "subscribe", "topic": "/run/info"}', "not readable"),
    ('{"op": "subscribe", "topic": "/advisory/advice", "type": "std_msgs/String"}', "has type"),
    ('{"op": "subscribe", "topic": "/advisory/advice", "throttle_rate": -5}', "throttle_rate"),
    ('{"op": "publish", "topic": "/advisory/advice", "msg": {}}', "not writable"),
    ('{"op": "advertise", "topic": "/train/state", "type": "train_advisory_msgs/TrainState"}', "not writable"),
    ('{"op": "publish", "topic": "/journey", "msg": {"destination_m": "far"}}', "destination_m: must be a number"),
    ('{"op": "publish", "topic": "/journey", "msg": {"speed": 1}}', "speed: unknown field"),
    ('{"op": "unsubscribe", "topic": "/train/state"}', "not subscribed"),
    ("x" * 5000, "over the limit of 4096 bytes"),
])
def test_a_bad_request_gets_an_error_reply_and_the_connection_stays(bridge, request_text, fragment):
    with connect(bridge["url"]) as ws:
        ws.send(request_text)
        reply = recv_json(ws)
        assert reply["op"] == "status" and reply["level"] == "error"
        assert fragment in reply["msg"]
        # the same connection still works
        ws.send(json.dumps({"op": "call_service", "id": "t", "service": "/rosapi/topics"}))
        answer = recv_json(ws)
        assert answer["op"] == "service_response" and answer["result"] is True and answer["id"] == "t"


def test_an_unknown_service_is_answered_with_result_false(bridge):
    with connect(bridge["url"]) as ws:
        ws.send(json.dumps({"op": "call_service", "id": "s1", "service": "/replanner/set_parameters"}))
        answer = recv_json(ws)
        assert answer["result"] is False and "not available" in answer["values"] and answer["id"] == "s1"


def test_fifty_clients_subscribing_at_once_all_get_advice(bridge):
    probe = bridge["probe"]
    pub = probe.node.create_publisher(Advice, "/advisory/advice", STREAM)
    stack = contextlib.ExitStack()
    clients = [stack.enter_context(connect(bridge["url"])) for _ in range(50)]
    received = [0] * len(clients)
    stop = threading.Event()

    def reader(i, ws):
        while not stop.is_set():
            try:
                msg = json.loads(ws.recv(timeout=0.5))
            except TimeoutError:
                continue
            except Exception:  # noqa: BLE001 - closed at the end
                return
            if msg.get("op") == "publish":
                received[i] += 1

    try:
        for ws in clients:
            ws.send(json.dumps({"op": "subscribe", "topic": "/advisory/advice", "queue_length": 2}))
        threads = [threading.Thread(target=reader, args=(i, ws), daemon=True) for i, ws in enumerate(clients)]
        for t in threads:
            t.start()
        assert publish_until(probe, pub, lambda: min(received) >= 3, timeout_s=40), received
    finally:
        stop.set()
        stack.close()
    # and the server is still up for the next one
    with connect(bridge["url"]) as ws:
        ws.send(json.dumps({"op": "call_service", "service": "/rosapi/get_time"}))
        assert recv_json(ws)["result"] is True
    assert bridge["proc"].poll() is None


def test_throttle_rate_limits_what_a_client_receives(bridge):
    probe = bridge["probe"]
    pub = probe.node.create_publisher(Advice, "/advisory/advice", STREAM)
    with connect(bridge["url"]) as ws:
        ws.send(json.dumps({"op": "subscribe", "topic": "/advisory/advice", "throttle_rate": 500}))
        # wait for the first message (discovery), then count over 2 s of 20 Hz publishing
        got = []

        def first():
            try:
                got.append(json.loads(ws.recv(timeout=0.01)))
            except TimeoutError:
                pass
            return bool(got)

        assert publish_until(probe, pub, first)
        count, t_end = 0, time.monotonic() + 2.0
        while time.monotonic() < t_end:
            pub.publish(advice(0))
            try:
                while True:
                    json.loads(ws.recv(timeout=0.05))
                    count += 1
            except TimeoutError:
                pass
        assert 2 <= count <= 6, count


def test_rate_limit_answers_and_drops(bridge):
    with connect(bridge["url"]) as ws:
        for _ in range(400):
            ws.send(json.dumps({"op": "call_service", "service": "/rosapi/get_time"}))
        replies = []
        try:
            while True:
                replies.append(recv_json(ws, timeout=2.0))
        except TimeoutError:
            pass
        errors = [r for r in replies if r["op"] == "status"]
        answered = [r for r in replies if r["op"] == "service_response"]
        assert errors and "rate limit" in errors[0]["msg"]
        assert 150 <= len(answered) < 400


def test_http_serves_the_driver_display_and_404s(bridge):
    import urllib.error
    import urllib.request

    with urllib.request.urlopen(f"http://127.0.0.1:{bridge['port']}/", timeout=10) as r:
        assert r.status == 200 and b"<html" in r.read().lower()
    with pytest.raises(urllib.error.HTTPError) as info:
        urllib.request.urlopen(f"http://127.0.0.1:{bridge['port']}/../../etc/passwd", timeout=10)
    assert info.value.code == 404


def test_the_driver_display_connects_and_follows_the_train_in_chromium(bridge, tmp_path):
    import base64

    from train_advisory_msgs.msg import AdvisoryPlan

    probe = bridge["probe"]
    pub_advice = probe.node.create_publisher(Advice, "/advisory/advice", STREAM)
    pub_plan = probe.node.create_publisher(AdvisoryPlan, "/advisory/plan", LATCHED)
    starts = [60_000.0 + 200.0 * k for k in range(60)]
    pub_plan.publish(AdvisoryPlan(plan_id="p1", journey_id="besancon_belfort", status=AdvisoryPlan.STATUS_OK,
                                  planned_from_position_m=60_000.0, destination_m=131_000.0,
                                  segment_start_m=starts, segment_end_m=[s + 200.0 for s in starts],
                                  u=[0.5] * 60, planned_speed_mps=[80.0 - 0.2 * k for k in range(60)],
                                  passing_time_s=[2.5 * k for k in range(60)],
                                  speed_limit_mps=[88.9 if k < 30 else 83.3 for k in range(60)],
                                  predicted_energy_j=900 * 3.6e6))
    browser = Chromium(tmp_path)
    try:
        browser.call("Page.enable")
        browser.call("Page.navigate", url=f"http://127.0.0.1:{bridge['port']}/")

        speed_kmh = []

        def shows(i, **kw):
            a = Advice(plan_id="p1", status=kw.get("status", Advice.STATUS_OK), action=kw.get("action", "coast"),
                       u=0.0, position_m=60_000.0 + 50.0 * i, speed_mps=70.0 + 0.5 * i, target_speed_mps=72.0,
                       time_ahead_s=-4.0, consumed_energy_j=3.6e6 * i, predicted_energy_j=800 * 3.6e6,
                       predicted_arrival_error_s=3.2, on_time_probability=0.92)
            pub_advice.publish(a)
            probe.executor.spin_once(timeout_sec=0.25)
            v = browser.display()
            speed_kmh.append(v.get("speed"))
            return v

        deadline = time.monotonic() + 45
        i, v = 0, {}
        while time.monotonic() < deadline:
            v = shows(i)
            i += 1
            if v.get("conn") == "connected" and v.get("speed") not in (None, "–") and "besancon" in v.get("journey"):
                break
        assert v.get("conn") == "connected", v
        first = float(v["speed"])
        for _ in range(12):       # the train moves on: the display follows
            v = shows(i)
            i += 1
        assert float(v["speed"]) > first, (first, v)
        assert v["action"] == "COAST" and v["status"] == "PLAN OK" and "behind" in v["ahead"]
        assert v["forecast"] == "arrives 3 s late, 92 % on time", v
        assert "hidden" in v["banner"]
        shot = browser.call("Page.captureScreenshot", format="png")["data"]
        (tmp_path / "dmi.png").write_bytes(base64.b64decode(shot))
        # stale advice is visible at a glance
        for _ in range(6):
            v = shows(i, status=Advice.STATUS_STALE, action="none")
            i += 1
        assert v["status"] == "PLAN STALE" and "stale" in v["banner"]
    finally:
        browser.close()


def test_a_bad_bridge_parameter_is_named_and_exits_2(ros_domain):
    proc = subprocess.run([str(BIN / "train-advisory-bridge"), "--ros-args", "-p", "readable_topics:=[/nope]",
                           "-p", f"port:={free_port()}"], env=env_for(ros_domain), capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 2
    assert "rosbridge.readable_topics" in proc.stderr and "/nope" in proc.stderr


def test_clients_over_the_limit_are_refused_and_the_others_kept(ros_domain):
    from websockets.exceptions import InvalidStatus

    port = free_port()
    proc = start_bridge(port, ros_domain, "max_clients:=2")
    try:
        url = f"ws://127.0.0.1:{port}"
        with connect(url) as a, connect(url) as b:
            with pytest.raises(InvalidStatus) as info:
                connect(url)
            assert info.value.response.status_code == 503
            for ws in (a, b):
                ws.send(json.dumps({"op": "call_service", "service": "/rosapi/get_time"}))
                assert recv_json(ws)["result"] is True
    finally:
        proc.terminate()
        proc.communicate(timeout=30)

"""The rosbridge endpoint's defences: who may connect (Origin, Host, token, slots), malformed
frames answered on a connection that stays up, the HTTP side (paths, headers), the ROS side
(a failing callback, the bounded hand-off) and integer values for float parameters.

Real bridge processes on 127.0.0.1 with real DDS on loopback (a ROS_DOMAIN_ID per bridge); the hand-off
and the ROS thread are also checked in-process with stand-ins (no DDS)."""

import base64
import contextlib
import http.client
import json
import os
import signal
import subprocess
import sys
import threading
import time

import pytest

rclpy = pytest.importorskip("rclpy")
from browser import Chromium, free_port  # noqa: E402
from ros_support import BIN, Probe, env_for, start_bridge  # noqa: E402
from train_advisory_msgs.msg import Advice, Journey, TrainState  # noqa: E402
from websockets.exceptions import InvalidStatus  # noqa: E402
from websockets.sync.client import connect  # noqa: E402

from train_advisory.io import web_policy  # noqa: E402
from train_advisory.ros import bridge_node  # noqa: E402
from train_advisory.ros import common as ros_common  # noqa: E402
from train_advisory.ros.common import LATCHED, STREAM  # noqa: E402

BRIDGE = [str(BIN / "train-advisory-bridge")]


def start(port: int, domain: int, *params: str, command=BRIDGE) -> subprocess.Popen:
    """A bridge process on 127.0.0.1:port (``-p`` params), once it accepts connections."""
    return start_bridge(port, domain, *params, command=command)


def stop(proc: subprocess.Popen) -> str:
    proc.terminate()
    out = proc.communicate(timeout=30)[0]
    assert proc.returncode == 0, out
    return out


@pytest.fixture(scope="module")
def bridge(module_ros_domain):
    port = free_port()
    # max_messages_per_s:=200 is an integer for a float parameter: accepted
    proc = start(port, module_ros_domain, "max_messages_per_s:=200", "allowed_origins:=['http://dash.example:8080']",
                 "diagnostics_period_s:=0.5")
    probe = Probe(module_ros_domain)
    yield {"port": port, "url": f"ws://127.0.0.1:{port}", "probe": probe, "proc": proc}
    probe.close()
    stop(proc)


def handshake(port: int, origin: str | None = None, host: str | None = None, path: str = "/") -> int:
    """The HTTP status of a websocket opening handshake with these Origin and Host headers."""
    headers = {"Host": host or f"127.0.0.1:{port}", "Upgrade": "websocket", "Connection": "Upgrade",
               "Sec-WebSocket-Key": base64.b64encode(os.urandom(16)).decode(), "Sec-WebSocket-Version": "13"}
    if origin is not None:
        headers["Origin"] = origin
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    try:
        conn.request("GET", path, headers=headers)
        return conn.getresponse().status
    finally:
        conn.close()


def http_get(port: int, path: str, host: str | None = None) -> http.client.HTTPResponse:
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    conn.request("GET", path, headers={"Host": host or f"127.0.0.1:{port}"})
    response = conn.getresponse()
    response.body = response.read()
    conn.close()
    return response


def recv_json(ws, timeout=10.0):
    return json.loads(ws.recv(timeout=timeout))


def answers(ws) -> bool:
    """The connection is up and answers a request."""
    ws.send(json.dumps({"op": "call_service", "id": "alive", "service": "/rosapi/topics"}))
    reply = recv_json(ws)
    return reply["op"] == "service_response" and reply["result"] is True and reply["id"] == "alive"


# -- item 1: who may connect ----------------------------------------------------------------------

@pytest.mark.parametrize("origin", ["http://evil.example", "null", "file://", "http://127.0.0.1:1",
                                    "https://127.0.0.1:{port}", "http://dash.example:8081", "http://127.0.0.1.evil.example"])
def test_a_page_from_another_origin_is_refused_with_403(bridge, origin):
    port = bridge["port"]
    assert handshake(port, origin=origin.format(port=port)) == 403
    with pytest.raises(InvalidStatus) as info:
        connect(bridge["url"], origin=origin.format(port=port))
    assert info.value.response.status_code == 403
    assert b"may not connect" in info.value.response.body


def test_the_display_origin_configured_origins_and_clients_without_an_origin_are_accepted(bridge):
    port = bridge["port"]
    assert handshake(port, origin=f"http://127.0.0.1:{port}") == 101
    assert handshake(port, origin=f"http://localhost:{port}", host=f"localhost:{port}") == 101
    assert handshake(port, origin=None) == 101                       # roslibpy, tools: no Origin
    for origin in (f"http://127.0.0.1:{port}", "http://dash.example:8080", None):
        with connect(bridge["url"], origin=origin) as ws:
            ws.send(json.dumps({"op": "call_service", "id": "t", "service": "/rosapi/topics"}))
            assert "/journey" in recv_json(ws)["values"]["topics"]


def test_a_host_that_is_not_this_bridge_is_refused_against_dns_rebinding(bridge):
    port = bridge["port"]
    # a page on evil.example whose name now resolves to 127.0.0.1: its Origin matches its Host
    assert handshake(port, origin=f"http://evil.example:{port}", host=f"evil.example:{port}") == 403
    assert handshake(port, origin=None, host=f"evil.example:{port}") == 403
    assert handshake(port, origin=None, host=f"127.0.0.1:{port + 1}") == 403
    assert handshake(port, origin=None, host="127.0.0.1") == 403      # port 80 is not this bridge
    r = http_get(port, "/", host=f"evil.example:{port}")
    assert r.status == 403 and b"not a name of this bridge" in r.body
    assert http_get(port, "/", host=f"localhost:{port}").status == 200


def test_writable_topics_need_the_token_when_one_is_set(ros_domain):
    port, domain = free_port(), ros_domain
    proc = start(port, domain, "write_token:=s3cret-token")
    probe = Probe(domain)
    journeys = []
    probe.node.create_subscription(Journey, "/journey", journeys.append, LATCHED)
    publish = {"op": "publish", "id": "p", "topic": "/journey", "msg": {"journey_id": "j"}}
    try:
        url = f"ws://127.0.0.1:{port}"
        with connect(url) as ws:
            ws.send(json.dumps(publish))
            reply = recv_json(ws)
            assert reply["op"] == "status" and reply["level"] == "error" and "needs authentication" in reply["msg"]
            ws.send(json.dumps({"op": "advertise", "topic": "/journey", "type": "train_advisory_msgs/Journey"}))
            assert "needs authentication" in recv_json(ws)["msg"]
            ws.send(json.dumps({"op": "auth", "mac": "guess", "client": "", "dest": "", "rand": "", "t": 0,
                                "level": "", "end": 0}))
            assert "wrong token" in recv_json(ws)["msg"]
            ws.send(json.dumps({"op": "subscribe", "topic": "/advisory/advice"}))   # reading needs no token
            assert answers(ws)
            # rosbridge's auth op (roslibpy's Ros.authenticate sends it): mac carries the token
            ws.send(json.dumps({"op": "auth", "mac": "s3cret-token", "client": "", "dest": "", "rand": "", "t": 0,
                                "level": "", "end": 0}))
            assert recv_json(ws) == {"op": "status", "level": "info", "msg": "authenticated"}
            publish["msg"]["journey_id"] = "with_auth_op"
            ws.send(json.dumps(publish))
            assert probe.spin_until(lambda: any(j.journey_id == "with_auth_op" for j in journeys), 20)
        assert not any(j.journey_id == "j" for j in journeys)
        # or the token on the URL; a wrong one is refused at the handshake
        with pytest.raises(InvalidStatus) as info:
            connect(f"{url}/?token=nope")
        assert info.value.response.status_code == 403
        with connect(f"{url}/?token=s3cret-token") as ws:
            publish["msg"]["journey_id"] = "with_url_token"
            ws.send(json.dumps(publish))
            assert probe.spin_until(lambda: any(j.journey_id == "with_url_token" for j in journeys), 20)
            assert answers(ws)
    finally:
        probe.close()
        stop(proc)


def test_the_display_has_reserved_slots_and_each_origin_a_quota(ros_domain, tmp_path):
    port, domain = free_port(), ros_domain
    proc = start(port, domain, "max_clients:=3", "reserved_display_slots:=1", "max_clients_per_origin:=2",
                 "allowed_origins:=['http://dash.example']")
    url, display = f"ws://127.0.0.1:{port}", f"http://127.0.0.1:{port}"

    def refused(origin):
        with pytest.raises(InvalidStatus) as info:
            connect(url, origin=origin)
        return info.value.response.status_code == 503

    try:
        with contextlib.ExitStack() as held:
            tools = [held.enter_context(connect(url)) for _ in range(2)]
            assert refused(None)                                   # the quota of clients without an Origin
            held.enter_context(connect(url, origin="http://dash.example"))
            assert refused("http://dash.example")                  # max_clients: 3 held
            # the driver display still gets in, in Chromium (roslibjs sends the page's Origin)
            browser = Chromium(tmp_path)
            try:
                browser.call("Page.navigate", url=f"{display}/")
                deadline = time.monotonic() + 30
                while time.monotonic() < deadline and browser.display().get("conn") != "connected":
                    time.sleep(0.3)
                assert browser.display().get("conn") == "connected"
                assert refused(display)                            # the one reserved slot is the browser's
            finally:
                browser.close()
            deadline = time.monotonic() + 10                       # the browser's slot is given back
            while True:
                try:
                    ws = held.enter_context(connect(url, origin=display))
                    break
                except InvalidStatus:
                    assert time.monotonic() < deadline, "the display's slot was not given back"
                    time.sleep(0.2)
            assert answers(ws)
            for ws in tools:
                assert answers(ws)
    finally:
        stop(proc)


# -- item 6: malformed frames get a status reply, the connection stays ------------------------------

JOURNEY_PUB = '{{"op": "publish", "topic": "/journey", "msg": {msg}}}'


@pytest.mark.parametrize("frame, fragment", [
    ("[" * 3000 + "]" * 3000, "nested deeper than"),
    ('{"op": "call_service", "id": ' + "[" * 40 + "]" * 40 + "}", "nested deeper than"),
    ('{"op": "call_service", "id": NaN, "service": "/rosapi/topics"}', "NaN is not a JSON number"),
    ('{"op": "call_service", "service": NaN}', "NaN is not a JSON number"),
    ('{"op": "call_service", "service": -Infinity}', "-Infinity is not a JSON number"),
    ('{"op": "call_service", "service": 1e999}', "too large for a float"),
    ('{"op": "call_service", "service": 5}', "needs a field 'service'"),
    ('{"op": "call_service", "id": {"a": 1}, "service": "/rosapi/topics"}', "id must be a string"),
    ('{"op": "call_service", "id": "' + "x" * 300 + '", "service": "/rosapi/topics"}', "id must be a string"),
    ('{"op": "\\ud800"}', "lone surrogate"),
    ('{"op": "call_service", "service": "/rosapi/topics", "\\udc00": 1}', "lone surrogate"),
    (JOURNEY_PUB.format(msg='{"journey_id": "\\ud800x"}'), "lone surrogate"),
    (JOURNEY_PUB.format(msg='{"header": {"stamp": {"sec": 1, "nanosec": -1}}}'), "header.stamp.nanosec"),
    (JOURNEY_PUB.format(msg='{"header": {"stamp": {"sec": 1, "nanosec": 1000000000}}}'), "header.stamp.nanosec"),
    (JOURNEY_PUB.format(msg='{"header": {"stamp": {"sec": 99999999999}}}'), "header.stamp.sec"),
    (JOURNEY_PUB.format(msg='{"header": {"stamp": {"sec": -5}}}'), "header.stamp.sec"),
    (JOURNEY_PUB.format(msg='{"origin_m": null}'), "origin_m: must be a number, got null"),
    (JOURNEY_PUB.format(msg='{"origin_m": 1e400}'), "too large for a float"),
    (JOURNEY_PUB.format(msg='{"timing_point_position_m": [1.0, NaN]}'), "NaN is not a JSON number"),
    (JOURNEY_PUB.format(msg='{"timing_point_position_m": [1.0, null]}'), "timing_point_position_m[1]"),
    ('{"op": "subscribe", "topic": "/advisory/advice", "throttle_rate": NaN}', "NaN is not a JSON number"),
    ('{"op": "subscribe", "topic": "/advisory/advice", "throttle_rate": Infinity}', "Infinity is not a JSON number"),
    ('{"op": "subscribe", "topic": "/advisory/advice", "throttle_rate": 1e999}', "too large for a float"),
    ('{"op": "subscribe", "topic": "/advisory/advice", "throttle_rate": 1e12}', "throttle_rate must be"),
    ('{"op": "subscribe", "topic": "/advisory/advice", "throttle_rate": "fast"}', "throttle_rate must be"),
    ('{"op": "unsubscribe", "topic": ["/advisory/advice"]}', "not subscribed"),
])
def test_a_malformed_frame_gets_a_status_reply_and_the_connection_stays(bridge, frame, fragment):
    with connect(bridge["url"]) as ws:
        ws.send(frame)
        reply = recv_json(ws)
        assert reply["op"] == "status" and reply["level"] == "error", reply
        assert fragment in reply["msg"], reply
        assert answers(ws)
    assert bridge["proc"].poll() is None


def test_stamps_in_range_are_published(bridge):
    probe = bridge["probe"]
    journeys = []
    probe.node.create_subscription(Journey, "/journey", journeys.append, LATCHED)
    with connect(bridge["url"]) as ws:
        ws.send(JOURNEY_PUB.format(msg=json.dumps({"journey_id": "stamped", "origin_m": 3,
                                                   "header": {"stamp": {"sec": 2**31 - 1, "nanosec": 999_999_999}}})))
        assert probe.spin_until(lambda: any(j.journey_id == "stamped" for j in journeys), 20)
        assert answers(ws)
    got = [j for j in journeys if j.journey_id == "stamped"][-1]
    assert (got.header.stamp.sec, got.header.stamp.nanosec, got.origin_m) == (2**31 - 1, 999_999_999, 3.0)


def test_a_throttle_rate_within_range_is_accepted(bridge):
    with connect(bridge["url"]) as ws:
        ws.send(json.dumps({"op": "subscribe", "topic": "/advisory/advice", "throttle_rate": 3_600_000}))
        assert answers(ws)     # no error reply before the answer


@pytest.mark.parametrize("path", ["/" + "a" * 300, "/" + "b/" * 2000, "/dmi.js" + "x" * 250, "/%00", "/a\\b"])
def test_a_long_or_odd_path_is_404(bridge, path):
    r = http_get(bridge["port"], path)
    assert r.status == 404, (r.status, r.body)
    assert http_get(bridge["port"], "/").status == 200


@pytest.mark.parametrize("path", ["/", "/dmi.js", "/dmi.css", "/roslib.min.js", "/nope"])
def test_http_responses_have_the_security_headers(bridge, path):
    port = bridge["port"]
    r = http_get(port, path)
    assert r.status in (200, 404)
    assert r.getheader("X-Content-Type-Options") == "nosniff"
    assert r.getheader("X-Frame-Options") == "DENY"
    assert r.getheader("Referrer-Policy") == "no-referrer"
    csp = r.getheader("Content-Security-Policy")
    assert "default-src 'none'" in csp and "script-src 'self'" in csp and "frame-ancestors 'none'" in csp
    assert f"connect-src 'self' ws://127.0.0.1:{port};" in csp
    if path == "/dmi.js":
        assert r.getheader("Content-Type") in ("text/javascript", "application/javascript")


# -- item 6: the ROS side ---------------------------------------------------------------------------

INJECT = """
import sys
from train_advisory.ros import bridge_node

real = bridge_node.to_json

def to_json(msg):
    if type(msg).__name__ == "Advice" and msg.action == "explode":
        raise RuntimeError("injected fault")
    return real(msg)

bridge_node.to_json = to_json
sys.exit(bridge_node.main())
"""


def test_a_failing_callback_is_logged_counted_on_diagnostics_and_the_bridge_stays_up(ros_domain):
    port, domain = free_port(), ros_domain
    proc = start(port, domain, "diagnostics_period_s:=0.3", command=[sys.executable, "-c", INJECT])
    probe = Probe(domain)
    pub = probe.node.create_publisher(Advice, "/advisory/advice", STREAM)
    try:
        with connect(f"ws://127.0.0.1:{port}") as ws:
            ws.send(json.dumps({"op": "subscribe", "topic": "/advisory/advice"}))
            ws.send(json.dumps({"op": "subscribe", "topic": "/diagnostics"}))
            advice, diags = [], []
            deadline = time.monotonic() + 40
            i = 0
            while time.monotonic() < deadline and not (advice and any(
                    int(d["callback_errors"]) >= 3 for d in diags)):
                i += 1
                pub.publish(Advice(plan_id="p", action="explode" if i % 2 else "hold", u=0.5))
                probe.executor.spin_once(timeout_sec=0.05)
                with contextlib.suppress(TimeoutError):
                    while True:
                        m = recv_json(ws, timeout=0.02)
                        if m.get("topic") == "/advisory/advice":
                            advice.append(m["msg"])
                        elif m.get("topic") == "/diagnostics":
                            for s in m["msg"]["status"]:
                                if s["name"] == "train_advisory/rosbridge":
                                    diags.append({kv["key"]: kv["value"] for kv in s["values"]} | {"_s": s})
            assert advice and all(a["action"] == "hold" for a in advice)   # the others still flow
            counted = [d for d in diags if int(d["callback_errors"]) >= 3]
            assert counted, diags[-3:]
            assert any(d["_s"]["level"] in ([1], 1) and "RuntimeError" in d["_s"]["message"] for d in diags)
            assert "injected fault" in counted[-1]["last_error"]
            assert answers(ws)
        assert proc.poll() is None
    finally:
        probe.close()
        out = stop(proc)
    assert "callback errors" in out and "injected fault" in out


class FakeNode:
    def __init__(self, **params):
        self.p = {**{k: v.default for k, v in bridge_node.PARAMS.items()}, **params}
        self.stats = bridge_node.Stats()
        self.logged = []

    def count(self, counter, text):
        setattr(self.stats, counter, getattr(self.stats, counter) + 1)
        self.logged.append(text)


class FakeLoop:
    def __init__(self):
        self.calls = []

    def call_soon_threadsafe(self, fn, *args):
        self.calls.append(fn)


def test_the_ros_to_asyncio_handoff_is_bounded_and_keeps_the_latched_newest():
    from train_advisory_msgs.msg import AdvisoryPlan

    node, loop = FakeNode(handoff_queue=10), FakeLoop()
    bridge = bridge_node.Bridge(node, loop)
    for i in range(5000):
        bridge.on_ros_message("/advisory/advice", Advice(plan_id=str(i)))
        if i % 1000 == 0:
            bridge.on_ros_message("/advisory/plan", AdvisoryPlan(plan_id=f"plan{i}"))
    assert len(loop.calls) == 1                    # one wake-up of asyncio, not one per message
    assert len(bridge.handoff) == 10 and node.stats.handoff_dropped == 4990
    sent = []
    bridge.fan_out = lambda topic, text: sent.append((topic, json.loads(text)["msg"]["plan_id"]))
    loop.calls[0]()
    assert sent == [("/advisory/plan", "plan4000")] + [("/advisory/advice", str(i)) for i in range(4990, 5000)]
    bridge.on_ros_message("/advisory/advice", Advice(plan_id="next"))
    assert len(loop.calls) == 2                    # drained: the next message wakes it again


def test_the_ros_thread_logs_counts_and_resumes_after_an_exception():
    node = FakeNode()

    class Context:
        def ok(self):
            return True

    class Executor:
        context = Context()
        spins = 0

        def spin(self):
            self.spins += 1
            if self.spins <= 2:
                raise RuntimeError(f"take failed {self.spins}")
            raise rclpy.executors.ExternalShutdownException()

    executor = Executor()
    thread = threading.Thread(target=ros_common.spin_counting_errors, args=(executor, node))
    thread.start()
    thread.join(timeout=10)
    assert not thread.is_alive() and executor.spins == 3
    assert node.stats.ros_thread_errors == 2 and "take failed 2" in node.logged[-1]


def test_a_host_on_all_interfaces_accepts_ip_hosts_and_names_it_is_given():
    node = FakeNode(host="0.0.0.0", port=9090, allowed_hosts=["das.train.example"])
    b = bridge_node.Bridge(node, FakeLoop())
    for host in ("127.0.0.1:9090", "localhost:9090", "[::1]:9090", "192.168.1.20:9090", "das.train.example:9090",
                 "DAS.train.example:9090"):
        assert b._host_problem(host) is None, host
    for host in ("evil.example:9090", "192.168.1.20:9091", "192.168.1.20", "", "a b:9090", "[::1:9090",
                 "x:9090:1"):
        assert b._host_problem(host) is not None, host
    loopback = bridge_node.Bridge(FakeNode(port=9090), FakeLoop())
    assert loopback._host_problem("192.168.1.20:9090") is not None
    assert web_policy.normalise_origin("HTTP://Dash.Example:80/") == "http://dash.example"
    assert web_policy.normalise_origin("null") is None and web_policy.normalise_origin("file://") is None


# -- item 7: an integer for a float parameter ----------------------------------------------------------

def test_an_integer_for_a_float_parameter_is_taken_and_a_bad_value_exits_2(ros_domain, tmp_path):
    params = tmp_path / "params.yaml"
    params.write_text("simulated_train:\n  ros__parameters:\n    rate: 10\n    dt_s: 1\n")
    node = subprocess.Popen([str(BIN / "train-advisory-simulated-train"), "--ros-args", "--params-file", str(params),
                             "-p", "advice_timeout_s:=5"], env=env_for(ros_domain), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    lines = []
    reader = threading.Thread(target=lambda: lines.extend(node.stdout), daemon=True)
    reader.start()
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not any("simulated train at" in x for x in lines):
            assert node.poll() is None, "".join(lines)
            time.sleep(0.2)
        # running on those parameters: it publishes its state (standing at the origin until a plan)
        probe = Probe(ros_domain)
        try:
            states = []
            probe.node.create_subscription(TrainState, "/train/state", states.append, STREAM)
            assert probe.spin_until(lambda: len(states) >= 3, 30), "".join(lines)
        finally:
            probe.close()
        assert node.poll() is None and any("simulated train at" in x for x in lines), "".join(lines)
    finally:
        node.send_signal(signal.SIGINT)
        node.wait(timeout=30)
        reader.join(timeout=5)
    assert node.returncode == 0, "".join(lines)
    for args, name in ((["-p", "rate:=fast"], "simulated_train.rate"), (["-p", "rate:=0"], "simulated_train.rate"),
                       (["-p", "state_every_steps:=2.5"], "simulated_train.state_every_steps")):
        proc = subprocess.run([str(BIN / "train-advisory-simulated-train"), "--ros-args", *args],
                              env=env_for(ros_domain), capture_output=True, text=True, timeout=60)
        assert proc.returncode == 2, (args, proc.stderr)
        assert proc.stderr.strip().count("\n") == 0 and name in proc.stderr, proc.stderr
    proc = subprocess.run([*BRIDGE, "--ros-args", "-p", "max_messages_per_s:=0", "-p", f"port:={free_port()}"],
                          env=env_for(ros_domain), capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "rosbridge.max_messages_per_s: must be >= 0.1" in proc.stderr, proc.stderr

"""Foxglove and Lichtblick: the Foxglove WebSocket endpoint, and what their
rosbridge player needs from the rosbridge endpoint (``/rosapi/topics_and_raw_types``, CBOR).

Real processes on 127.0.0.1 (the Foxglove node and the bridge), real DDS on loopback to a
test-side node (a ROS_DOMAIN_ID of its own), plain websocket clients speaking each protocol; the CBOR frames
are decoded with cbor2 and the CDR payloads with rclpy's own deserialiser."""

import contextlib
import json
import struct
import sys
import time
import tomllib
from pathlib import Path

import pytest

rclpy = pytest.importorskip("rclpy")
cbor2 = pytest.importorskip("cbor2")
import numpy as np  # noqa: E402
import yaml  # noqa: E402
from browser import free_port  # noqa: E402
from rclpy.serialization import deserialize_message  # noqa: E402
from ros_support import Probe, start_bridge  # noqa: E402
from train_advisory_msgs.msg import Advice, AdvisoryPlan  # noqa: E402
from websockets.exceptions import InvalidStatus  # noqa: E402
from websockets.sync.client import connect  # noqa: E402

from train_advisory.io import topics  # noqa: E402
from train_advisory.ros import msg_defs  # noqa: E402
from train_advisory.ros.common import LATCHED, STREAM  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
FOXGLOVE = [sys.executable, "-m", "train_advisory.ros.foxglove_node"]   # the entry point's module
SUBPROTOCOL = "foxglove.websocket.v1"
APP_ORIGIN = "https://app.foxglove.dev"


@pytest.fixture(scope="module")
def stack(module_ros_domain):
    fox_port, bridge_port = free_port(), free_port()
    fox = start_bridge(fox_port, module_ros_domain, "max_frame_bytes:=4096", f'allowed_origins:=["{APP_ORIGIN}"]',
                       command=FOXGLOVE)
    bridge = start_bridge(bridge_port, module_ros_domain, "max_messages_per_s:=200.0")
    probe = Probe(module_ros_domain)
    yield {"fox": f"ws://127.0.0.1:{fox_port}", "fox_port": fox_port, "bridge": f"ws://127.0.0.1:{bridge_port}",
           "probe": probe}
    probe.close()
    for proc in (fox, bridge):
        proc.terminate()
        out = proc.communicate(timeout=30)[0]
        assert proc.returncode == 0, out


def publish_until(probe, pub, make, done, timeout_s=30.0):
    deadline, i = time.monotonic() + timeout_s, 0
    while time.monotonic() < deadline:
        pub.publish(make(i))
        i += 1
        probe.executor.spin_once(timeout_sec=0.05)
        if done():
            return True
    return False


@contextlib.contextmanager
def fox_connect(url, **kw):
    """A Foxglove client: (the websocket, serverInfo, the advertised channels by topic)."""
    with connect(url, subprotocols=[SUBPROTOCOL], **kw) as ws:
        info = json.loads(ws.recv(timeout=10))
        adv = json.loads(ws.recv(timeout=10))
        yield ws, info, {c["topic"]: c for c in adv["channels"]}


def recv_binary(ws, want, timeout_s=0.05):
    """The next binary frame (None when none came within the timeout); text frames go to ``want``."""
    try:
        data = ws.recv(timeout=timeout_s)
    except TimeoutError:
        return None
    if isinstance(data, str):
        want.append(json.loads(data))
        return None
    return data


# -- the Foxglove WebSocket endpoint ---------------------------------------------------------------

def test_a_plain_client_gets_the_channels_with_ros2msg_schemas_and_decodes_advice(stack):
    probe = stack["probe"]
    pub = probe.node.create_publisher(Advice, "/advisory/advice", STREAM)
    with fox_connect(stack["fox"]) as (ws, info, channels):
        assert ws.subprotocol == SUBPROTOCOL
        assert info["op"] == "serverInfo" and info["capabilities"] == [] and info["sessionId"]
        assert list(channels) == list(topics.BRIDGE_READABLE)
        for topic, ch in channels.items():
            assert (ch["encoding"], ch["schemaEncoding"], ch["schemaName"]) == ("cdr", "ros2msg",
                                                                                 topics.type_of(topic))
            assert ch["schema"] == msg_defs.full_text(topics.type_of(topic))
        advice = channels["/advisory/advice"]
        schema = advice["schema"]
        assert schema.startswith((ROOT / "msg" / "msg" / "Advice.msg").read_text().rstrip("\n"))
        assert f"\n{'=' * 80}\nMSG: std_msgs/Header\n" in schema and "\nMSG: builtin_interfaces/Time\n" in schema
        assert schema.count("MSG: ") == 2
        ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 42, "channelId": advice["id"]}]}))
        frames, texts = [], []

        def got():
            data = recv_binary(ws, texts)
            if data is not None:
                frames.append(data)
            return bool(frames)

        before = time.time_ns()
        assert publish_until(probe, pub, lambda i: Advice(plan_id="p7", action="coast", u=-0.5 + i * 1e-3,
                                                         position_m=2000.0 + i, speed_mps=40.0), got), texts
        data = frames[0]
        opcode, sid, stamp = struct.unpack_from("<BIQ", data)
        assert (opcode, sid) == (0x01, 42) and before - 10**9 < stamp < time.time_ns() + 10**9
        msg = deserialize_message(data[13:], Advice)
        assert isinstance(msg, Advice) and msg.plan_id == "p7" and msg.action == "coast"
        assert msg.position_m >= 2000.0 and msg.speed_mps == 40.0 and -0.5 <= msg.u < 0.5
        assert texts == []
        # unsubscribed: no more frames
        ws.send(json.dumps({"op": "unsubscribe", "subscriptionIds": [42]}))
        time.sleep(0.3)
        while recv_binary(ws, texts, 0.2) is not None:   # what was already on its way
            pass
        frames.clear()
        assert not publish_until(probe, pub, lambda i: Advice(plan_id="after"), got, timeout_s=1.5)
        assert texts == []


def test_a_latched_plan_reaches_a_client_that_subscribes_later(stack):
    probe = stack["probe"]
    pub = probe.node.create_publisher(AdvisoryPlan, "/advisory/plan", LATCHED)
    pub.publish(AdvisoryPlan(plan_id="latched", u=[0.5, 0.0, -1.0], segment_start_m=[0.0, 200.0, 400.0]))
    for sid in (1, 2):    # the first client's subscription creates the ROS one; the second gets the kept one
        with fox_connect(stack["fox"]) as (ws, _, channels):
            ws.send(json.dumps({"op": "subscribe",
                                "subscriptions": [{"id": sid, "channelId": channels["/advisory/plan"]["id"]}]}))
            texts, data = [], None
            deadline = time.monotonic() + 20
            while data is None and time.monotonic() < deadline:
                probe.executor.spin_once(timeout_sec=0.05)
                data = recv_binary(ws, texts, 0.1)
            assert data is not None, texts
            msg = deserialize_message(data[13:], AdvisoryPlan)
            assert msg.plan_id == "latched" and list(msg.u) == [0.5, 0.0, -1.0]
            assert struct.unpack_from("<I", data, 1)[0] == sid


@pytest.mark.parametrize("request_frame, level, fragment", [
    ("{not json", 2, "not valid JSON"),
    ('["subscribe"]', 2, "string field 'op'"),
    ('{"op": "advertise", "channels": []}', 2, "not supported"),
    ('{"op": "subscribe", "subscriptions": [{"id": 1, "channelId": 999}]}', 2, "not advertised"),
    ('{"op": "subscribe", "subscriptions": [{"id": -1, "channelId": 1}]}', 2, "integer 'id'"),
    ('{"op": "subscribe", "subscriptions": {"id": 1}}', 2, "a list of {id, channelId}"),
    ('{"op": "unsubscribe", "subscriptionIds": [77]}', 1, "no subscription 77"),
    (b"\x01\x00\x00\x00\x00", 2, "read-only"),
    ("x" * 5000, 2, "over the limit of 4096 bytes"),
])
def test_requests_it_does_not_understand_get_a_status_and_the_connection_stays(stack, request_frame, level,
                                                                                fragment):
    with fox_connect(stack["fox"]) as (ws, _, channels):
        ws.send(request_frame)
        status = json.loads(ws.recv(timeout=10))
        assert status["op"] == "status" and status["level"] == level and fragment in status["message"], status
        # still serving: a valid subscribe, then the same id again is refused
        sub = {"op": "subscribe", "subscriptions": [{"id": 5, "channelId": channels["/train/state"]["id"]}]}
        ws.send(json.dumps(sub))
        ws.send(json.dumps(sub))
        status = json.loads(ws.recv(timeout=10))
        assert status["level"] == 2 and "already in use" in status["message"]


def test_the_handshake_keeps_the_bridges_origin_and_host_policy(stack):
    url, port = stack["fox"], stack["fox_port"]
    for headers, code in (({"Origin": "http://evil.example"}, 403), ({"Origin": "null"}, 403),
                          ({"Origin": f"http://127.0.0.1:{port}"}, 403),   # no page of its own is served
                          ({"Host": f"evil.example:{port}"}, 403)):
        with pytest.raises(InvalidStatus) as err:
            connect(url, subprotocols=[SUBPROTOCOL], additional_headers=headers, open_timeout=10)
        assert err.value.response.status_code == code, headers
    with pytest.raises(InvalidStatus) as err:       # not the Foxglove subprotocol
        connect(url, open_timeout=10)
    assert err.value.response.status_code == 400
    with fox_connect(url, additional_headers={"Origin": APP_ORIGIN}) as (_, info, _):   # an allowed origin
        assert info["op"] == "serverInfo"


class FakeNode:
    def __init__(self, **params):
        from train_advisory.ros import foxglove_node

        self.p = {**{k: v.default for k, v in foxglove_node.PARAMS.items()}, **params}
        self.stats = foxglove_node.Stats()

    def count(self, counter, text):
        setattr(self.stats, counter, getattr(self.stats, counter) + 1)


class FakeConnection:
    def __init__(self):
        from websockets.protocol import State

        self.state = State.OPEN


def handshake(server, **headers):
    from websockets.datastructures import Headers
    from websockets.http11 import Request

    base = {"Host": "127.0.0.1:8765", "Upgrade": "websocket", "Sec-WebSocket-Protocol": SUBPROTOCOL}
    merged = {**base, **{k.replace("_", "-"): v for k, v in headers.items()}}
    given = [(k, v) for k, v in merged.items() if v is not None]
    response = server.process_request(FakeConnection(), Request("/", Headers(given)))
    return 101 if response is None else response.status_code


def test_null_and_file_origins_only_with_allow_null_origin_and_the_client_limits():
    from train_advisory.ros.foxglove_node import FoxgloveServer

    strict = FoxgloveServer(FakeNode(port=8765), loop=None)
    for origin in ("null", "file://", "http://evil.example", APP_ORIGIN):
        assert handshake(strict, Origin=origin) == 403, origin
    assert handshake(strict, Host="evil.example:8765") == 403
    assert handshake(strict, Sec_WebSocket_Protocol="foxglove.sdk.v1") == 400
    assert handshake(strict, Upgrade=None) == 426
    assert handshake(strict) == 101                                    # no Origin: a native client or a tool
    lax = FoxgloveServer(FakeNode(port=8765, allow_null_origin=True, max_clients=4, max_clients_per_origin=2),
                         loop=None)
    assert handshake(lax, Origin="http://evil.example") == 403         # still only null and file:// besides
    assert [handshake(lax, Origin=o) for o in ("null", "file://", "null")] == [101, 101, 503]   # one origin: 2
    assert [handshake(lax), handshake(lax), handshake(lax)] == [101, 101, 503]   # max_clients 4 in all
    assert lax.stats.refused_full == 2 and strict.stats.refused_origin == 4


def test_the_handoff_from_ros_is_bounded_and_keeps_the_latched_newest():
    from train_advisory.ros.foxglove_node import FoxgloveServer

    class Loop:
        calls = []

        def call_soon_threadsafe(self, fn):
            self.calls.append(fn)

    node, loop = FakeNode(handoff_queue=10), Loop()
    server = FoxgloveServer(node, loop)
    for i in range(500):
        server.on_ros_message("/advisory/advice", b"advice%d" % i)
        server.on_ros_message("/advisory/plan", b"plan%d" % i)
    assert len(loop.calls) == 1 and len(server.handoff) == 10 and node.stats.handoff_dropped == 490
    assert server.handoff_latched["/advisory/plan"][1] == b"plan499"
    loop.calls[0]()
    assert server.latest["/advisory/plan"][1] == b"plan499" and not server.handoff


# -- the rosbridge endpoint: what Foxglove's rosbridge player asks -----------------------------------

def test_rosapi_topics_and_raw_types_lists_the_topics_with_their_full_definitions(stack):
    with connect(stack["bridge"]) as ws:
        ws.send(json.dumps({"op": "call_service", "service": "/rosapi/topics_and_raw_types", "id": "t1"}))
        reply = json.loads(ws.recv(timeout=10))
    assert reply["op"] == "service_response" and reply["result"] is True and reply["id"] == "t1"
    values = reply["values"]
    # the allowed topics, then the /rosout every ROS 2 graph has (how Foxglove tells ROS 2 from ROS 1)
    expected = [*sorted(set(topics.BRIDGE_READABLE) | set(topics.BRIDGE_WRITABLE)), "/rosout"]
    assert values["topics"] == expected
    assert values["types"] == [topics.type_of(t) for t in expected[:-1]] + ["rcl_interfaces/msg/Log"]
    assert len(values["typedefs_full_text"]) == len(expected)
    for topic, type_, text in zip(values["topics"], values["types"], values["typedefs_full_text"]):
        assert text == msg_defs.full_text(type_), topic
    plan = values["typedefs_full_text"][expected.index("/advisory/plan")]
    assert plan.startswith((ROOT / "msg" / "msg" / "AdvisoryPlan.msg").read_text().rstrip("\n"))
    assert "MSG: std_msgs/Header" in plan and "MSG: builtin_interfaces/Time" in plan
    assert "string msg" in values["typedefs_full_text"][-1] and "MSG: builtin_interfaces/Time" in \
        values["typedefs_full_text"][-1]
    diag = values["typedefs_full_text"][expected.index("/diagnostics")]
    for dep in ("std_msgs/Header", "builtin_interfaces/Time", "diagnostic_msgs/DiagnosticStatus",
                "diagnostic_msgs/KeyValue"):
        assert diag.count(f"\nMSG: {dep}\n") == 1, dep


TYPED = {69: "<u2", 70: "<u4", 71: "<u8", 72: "i1", 77: "<i2", 78: "<i4", 79: "<i8", 85: "<f4", 86: "<f8"}


def _typed_arrays(tag, *_):
    """cbor2 tag hook (cbor2 6 passes the tag and whether it is inside a map key): RFC 8746 typed
    arrays as lists (what roslibjs makes typed arrays of)."""
    if tag.tag in TYPED:
        return np.frombuffer(tag.value, dtype=TYPED[tag.tag]).tolist()
    return tag


def test_a_cbor_subscription_gets_binary_frames_that_decode_to_the_json_message(stack):
    probe = stack["probe"]
    pub = probe.node.create_publisher(AdvisoryPlan, "/advisory/plan", LATCHED)
    with connect(stack["bridge"]) as as_json, connect(stack["bridge"]) as as_cbor:
        as_json.send(json.dumps({"op": "subscribe", "topic": "/advisory/plan"}))
        as_cbor.send(json.dumps({"op": "subscribe", "topic": "/advisory/plan", "compression": "cbor"}))
        got_json, got_cbor = [], []

        def pairs():
            """(JSON, CBOR) decodings of the same publication (the clients subscribed at their own moments)."""
            from_json = [json.loads(f) for f in got_json if isinstance(f, str) and "cbor-plan" in f]
            from_cbor = [cbor2.loads(f, tag_hook=_typed_arrays) for f in got_cbor if isinstance(f, bytes)]
            by_energy = {m["msg"]["predicted_energy_j"]: m for m in from_cbor if m["msg"]["plan_id"] == "cbor-plan"}
            return [(j, by_energy[j["msg"]["predicted_energy_j"]]) for j in from_json
                    if j["msg"]["predicted_energy_j"] in by_energy]

        def collect():
            for ws, out in ((as_json, got_json), (as_cbor, got_cbor)):
                try:
                    out.append(ws.recv(timeout=0.05))
                except TimeoutError:
                    pass
            return bool(pairs())

        def make(i):
            return AdvisoryPlan(plan_id="cbor-plan", journey_id="j", status=1, u=[0.25, -1.0, 0.0],
                                segment_start_m=[0.0, 200.0, 400.0], passing_time_s=[0.0, 12.5, 30.125],
                                predicted_energy_j=1.5e9 + i)

        assert publish_until(probe, pub, make, collect, timeout_s=30)
        assert all(isinstance(f, bytes) for f in got_cbor), got_cbor     # binary frames only
        from_json, from_cbor = pairs()[-1]
        assert from_cbor == from_json
        raw = cbor2.loads(got_cbor[-1])                  # the arrays are tagged float64 typed arrays
        assert isinstance(raw["msg"]["u"], cbor2.CBORTag) and raw["msg"]["u"].tag == 86


def test_a_cbor_raw_subscription_gets_the_cdr_bytes_as_foxgloves_rosbridge_player_reads_them(stack):
    probe = stack["probe"]
    pub = probe.node.create_publisher(Advice, "/advisory/advice", STREAM)
    with connect(stack["bridge"]) as ws:
        ws.send(json.dumps({"op": "subscribe", "topic": "/advisory/advice", "compression": "cbor-raw"}))
        frames = []

        def got():
            try:
                frames.append(ws.recv(timeout=0.05))
            except TimeoutError:
                pass
            return bool(frames)

        before = time.time()
        assert publish_until(probe, pub, lambda i: Advice(plan_id="raw", action="brake", u=-1.0, position_m=5.0 + i),
                             got)
    assert isinstance(frames[0], bytes)
    frame = cbor2.loads(frames[0])
    assert frame["op"] == "publish" and frame["topic"] == "/advisory/advice"
    assert set(frame["msg"]) == {"secs", "nsecs", "bytes"} and 0 <= frame["msg"]["nsecs"] < 10**9
    assert before - 5 < frame["msg"]["secs"] + frame["msg"]["nsecs"] * 1e-9 < time.time() + 5
    msg = deserialize_message(frame["msg"]["bytes"], Advice)
    assert (msg.plan_id, msg.action, msg.u) == ("raw", "brake", -1.0) and msg.position_m >= 5.0


def test_an_unknown_compression_gets_a_status_error(stack):
    with connect(stack["bridge"]) as ws:
        ws.send(json.dumps({"op": "subscribe", "topic": "/advisory/advice", "compression": "png", "id": "c1"}))
        status = json.loads(ws.recv(timeout=10))
        assert status["op"] == "status" and status["level"] == "error" and status["id"] == "c1"
        assert "compression 'png' is not supported" in status["msg"] and "cbor" in status["msg"]
        ws.send(json.dumps({"op": "call_service", "service": "/rosapi/topics", "id": "still"}))
        assert json.loads(ws.recv(timeout=10))["id"] == "still"


# -- the command line and the files ------------------------------------------------------------------

def test_demo_and_stack_add_the_foxglove_node_only_when_asked(tmp_path):
    from train_advisory.app.cli import build_parser
    from train_advisory.app.cli.demo import demo_stack
    from train_advisory.app.cli.stack import with_foxglove
    from train_advisory.app.supervisor import load_stack
    from train_advisory.errors import InputError
    from train_advisory.io.resources import config_dir

    plain = demo_stack(port=9100, rate=5.0, summary_file=str(tmp_path / "s.json"), exit_on_arrival=True, domain="90")
    assert "foxglove" not in [n.name for n in plain.nodes]
    config = demo_stack(port=9100, rate=5.0, summary_file=str(tmp_path / "s.json"), exit_on_arrival=True,
                        domain="90", foxglove_port=8799, foxglove_origins=[APP_ORIGIN])
    assert [n.name for n in config.nodes] == [n.name for n in plain.nodes] + ["foxglove"]
    node = config.nodes[-1]
    assert node.command == ["train-advisory-foxglove", "--ros-args", "--params-file", str(config_dir() / "nodes.yaml"),
                            "-p", "host:=127.0.0.1", "-p", "port:=8799", "-p", f'allowed_origins:=["{APP_ORIGIN}"]']
    assert with_foxglove(plain, 8799, allow_null_origin=True).nodes[-1].command[-2:] == ["-p",
                                                                                       "allow_null_origin:=true"]
    assert node.restart and not node.exit_stack
    with pytest.raises(InputError, match="rosbridge port"):
        demo_stack(port=9100, rate=5.0, summary_file="x", exit_on_arrival=True, domain="90", foxglove_port=9100)
    args = build_parser().parse_args(["stack", "--config", "config/stack/demo.yaml", "--foxglove-port", "8765"])
    stacked = with_foxglove(load_stack(ROOT / "config" / "stack" / "demo.yaml"), args.foxglove_port)
    assert stacked.nodes[-1].command[-2:] == ["-p", "port:=8765"]
    args = build_parser().parse_args(["demo", "--foxglove-port", "8765", "--foxglove-origin", APP_ORIGIN,
                                      "--foxglove-allow-null-origin"])
    assert args.foxglove_port == 8765 and args.foxglove_origin == [APP_ORIGIN] and args.foxglove_allow_null_origin
    for port, origins in ((0, ()), (70000, ()), (8765, ["file://"])):
        with pytest.raises(InputError):
            with_foxglove(plain, port, origins)
    with pytest.raises(InputError, match="already has a node"):
        with_foxglove(config, 8800)
    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    assert scripts["train-advisory-foxglove"] == "train_advisory.ros.foxglove_node:main"


def test_the_nodes_file_and_the_foxglove_defaults_agree():
    from train_advisory.ros import foxglove_node

    params = yaml.safe_load((ROOT / "config" / "nodes.yaml").read_text())["foxglove"]["ros__parameters"]
    for name, value in params.items():
        assert foxglove_node.PARAMS[name].default == value, name
    assert params["host"] == "127.0.0.1"


def test_a_type_without_a_msg_file_gets_a_definition_from_its_fields(monkeypatch):
    monkeypatch.setattr(msg_defs, "_msg_file", lambda type_name: None)
    msg_defs.definition.cache_clear()
    msg_defs.full_text.cache_clear()
    try:
        text = msg_defs.full_text("train_advisory_msgs/msg/AdvisoryPlan")
        assert text.startswith("std_msgs/Header header\nstring plan_id\nstring journey_id\nuint8 status\n")
        assert "float64[] segment_start_m\n" in text and "\nMSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n" \
            in text
        diag = msg_defs.full_text("diagnostic_msgs/msg/DiagnosticArray")
        assert "diagnostic_msgs/DiagnosticStatus[] status" in diag and "byte level" in diag
    finally:
        msg_defs.definition.cache_clear()
        msg_defs.full_text.cache_clear()

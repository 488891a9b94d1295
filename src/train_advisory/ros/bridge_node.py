"""The rosbridge endpoint: a websocket server speaking the rosbridge v2 protocol, so unmodified
roslibpy and roslibjs clients (the driver display, dashboards) reach the stack's topics.

Why our own and not rosbridge_suite or the ``rosbridge-server-rs`` wheel: rosbridge_suite has no
wheel; the Rust server (0.1.x) is young, and the stack needs what neither gives as such — an
allow-list per topic, consumers that are read-only except for named inputs, frame-size and rate
limits with an error reply instead of a dropped connection, and the driver display served from
the same port. The protocol part is small: ``subscribe`` (``throttle_rate``, ``queue_length``,
``compression``), ``unsubscribe``, ``advertise``, ``unadvertise``, ``publish`` and ``call_service``
(``/rosapi/topics``, ``/rosapi/topics_and_raw_types``, ``/rosapi/get_time``: the stack has no other
service), with ``status`` replies for errors, as rosbridge sends them.

``/rosapi/topics_and_raw_types`` answers as rosapi does: ``topics``, ``types`` and
``typedefs_full_text`` (each type's ``.msg`` text with its dependencies appended,
:mod:`train_advisory.ros.msg_defs`), with ``/rosout`` (:data:`ROSOUT`) after the allowed topics as
in any ROS 2 graph: what Foxglove's and Lichtblick's rosbridge player ask first.
``compression: "cbor"`` on a subscribe sends that subscription's messages as binary frames holding
the CBOR encoding of the ``publish`` object, as rosbridge does (numeric arrays as RFC 8746 typed
arrays, byte arrays as byte strings: :func:`msg_json.to_cbor_values`); ``"cbor-raw"`` (what that
player subscribes with) sends ``{"secs", "nsecs", "bytes"}`` with the serialised CDR message as
``msg``; ``"none"`` (the default) is JSON text; any other value is a status error.

Who may connect (the threat model: docs/faults.md): a browser sends an ``Origin``; only the
bridge's own origin (``http://`` + the Host it was reached by: the driver display) and the
``allowed_origins`` are accepted, any other page (``http://evil.example``, ``null``, ``file://``)
gets HTTP 403. The ``Host`` must name this machine (127.0.0.1, localhost, ::1, the bound address,
``allowed_hosts``; any IP literal when bound to all interfaces), so a DNS-rebound name is refused
too. Clients without an ``Origin`` (roslibpy, tools: not a browser page) are accepted. With a
``write_token``, advertising and publishing need ``{"op": "auth", "mac": TOKEN}`` first (or
``?token=TOKEN`` on the URL). Connections: ``max_clients``, plus ``reserved_display_slots`` that
only the display's origin may use, and at most ``max_clients_per_origin`` from one origin (clients
without one count as one origin).

Every request that is not understood gets a ``status`` error reply and the connection stays: JSON
that is not valid, NaN or Infinity (refused in every numeric field; ``null`` in a float field
too), deep nesting, lone surrogates, ids that are not strings or integers, stamps out of range,
throttle rates that are not a finite number of milliseconds up to an hour.

The websocket endpoint itself (the handshake's Host, Origin and admission checks, the HTTP
replies' headers, the frame-size and rate limits, the hand-off, the counts) is the one the
Foxglove endpoint uses too, without ROS: :mod:`train_advisory.io.web_endpoint`; this module is the
rosbridge protocol on it and the ROS side.

Threads: rclpy spins in its own thread; the websocket server runs on asyncio in the main thread.
A ROS message is converted to JSON once in the ROS thread, then handed to asyncio through the
endpoint's bounded hand-off (``handoff_queue`` stream messages, the newest of each latched topic; the
oldest stream messages are dropped and counted when asyncio falls behind) and queued to each
subscribed client (a bounded queue per client and topic: a slow client loses its oldest
messages, never blocks the others). A callback that raises is logged and counted, never ends the
ROS thread; the counts are on ``/diagnostics`` (``train_advisory/rosbridge``).
"""

from __future__ import annotations

import asyncio
import collections
import hmac
import json
import math
import mimetypes
import sys
import time
import urllib.parse
from dataclasses import dataclass, field
from http import HTTPStatus
from pathlib import Path

import cbor2

from train_advisory.io import topics
from train_advisory.io.resources import dmi_dir
from train_advisory.io.web_endpoint import (
    EndpointClient,
    EndpointSettings,
    EndpointStats,
    HandshakeVerdict,
    Slot,
    WebEndpoint,
)
from train_advisory.io.web_policy import (
    LOOPBACK_NAMES,
    TOPIC_TYPES,
    host_list_problem,
    int_at_least,
    origin_list_problem,
    topic_list_problem,
)
from train_advisory.ros import msg_defs, msg_json
from train_advisory.ros.common import (
    EndpointNode,
    ParameterSpec,
    qos_for,
    serve_beside_asyncio,
)
from train_advisory.ros.msg_json import (
    MessageFieldError,
    from_json,
    message_class,
    normalise_type,
    to_cbor_values,
    to_json,
)

DMI_DIR = dmi_dir()
MAX_THROTTLE_MS = 3_600_000      # an hour: a larger throttle_rate (or Infinity) would never deliver
MAX_ID_CHARS = 256
MAX_PATH_CHARS = 256             # longer HTTP paths are 404 (no file of the display is named so)
MAX_AUTH_FAILURES = 5            # wrong tokens on one connection before it may not try again
CSP = ("default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self' data:; connect-src 'self'{ws}; "
       "base-uri 'none'; form-action 'none'; frame-ancestors 'none'")


PARAMS = {
    "host": ParameterSpec("127.0.0.1", "address to bind (127.0.0.1: this machine only)"),
    "port": ParameterSpec(9090, "websocket and display port (rosbridge's default 9090)"),
    "readable_topics": ParameterSpec(list(topics.BRIDGE_READABLE), "topics clients may subscribe to",
                                     check=topic_list_problem),
    "writable_topics": ParameterSpec(list(topics.BRIDGE_WRITABLE), "topics clients may publish to (inputs)",
                                     check=topic_list_problem),
    "max_frame_bytes": ParameterSpec(65536, "largest request accepted; larger ones get an error reply"),
    "max_messages_per_s": ParameterSpec(50.0, "requests per second per client (burst of as many)", low=0.1),
    "max_clients": ParameterSpec(200, "connections at once; more are refused with HTTP 503",
                                 check=int_at_least(1)),
    "reserved_display_slots": ParameterSpec(4, "connections beyond max_clients that only the driver display "
                                               "(the bridge's own origin) may use", check=int_at_least(0)),
    "max_clients_per_origin": ParameterSpec(100, "connections at once from one origin (clients without an Origin "
                                                 "count as one); more are refused with HTTP 503",
                                            check=int_at_least(1)),
    "allowed_origins": ParameterSpec([], "browser origins (http://host:port) allowed besides the bridge's own; "
                                         "pages from any other origin are refused with HTTP 403",
                                     check=origin_list_problem),
    "allowed_hosts": ParameterSpec([], "Host names accepted besides 127.0.0.1, localhost, ::1 and the bound "
                                       "address (a DNS name the display is opened by)", check=host_list_problem),
    "write_token": ParameterSpec("", "when set, advertising and publishing need {op: auth, mac: TOKEN} first "
                                     "(or ?token=TOKEN on the URL); empty: off"),
    "max_queue_length": ParameterSpec(100, "largest queue_length a subscription may ask for"),
    "handoff_queue": ParameterSpec(1000, "ROS messages waiting for the websocket side; beyond it the oldest "
                                         "stream messages are dropped and counted", check=int_at_least(1)),
    "diagnostics_period_s": ParameterSpec(2.0, "period of the bridge's status on /diagnostics", low=0.1),
    "dmi_dir": ParameterSpec("", "folder of the driver display served over HTTP (default: the package's)"),
    "roslibjs_file": ParameterSpec("", "roslib.min.js served as /roslib.min.js (default: the one setup.sh "
                                       "installs into the venv)"),
}
ROSLIBJS = Path(sys.prefix) / "share" / "train-advisory" / "node_modules" / "roslib" / "build" / "roslib.min.js"


@dataclass
class Stats(EndpointStats):
    """The bridge's counts, published on /diagnostics: the endpoint's, and wrong tokens."""

    auth_failures: int = 0


class BridgeNode(EndpointNode):
    """The ROS side: lazily created subscriptions and publishers for the allowed topics, and the
    bridge's own status on /diagnostics."""

    def __init__(self, **kwargs):
        super().__init__("rosbridge", PARAMS, Stats(), "train_advisory/rosbridge", **kwargs)
        self.readable = set(self.p["readable_topics"])
        self.writable = set(self.p["writable_topics"])
        self.pubs = {}

    def publisher(self, topic: str):
        with self.lock:
            if topic not in self.pubs:
                self.pubs[topic] = self.create_publisher(message_class(TOPIC_TYPES[topic]), topic, qos_for(topic))
            return self.pubs[topic]


COMPRESSIONS = ("none", "cbor", "cbor-raw")
# what rosbridge lists besides the allowed topics in /rosapi/topics_and_raw_types: the /rosout that
# every ROS 2 node publishes. Foxglove's and Lichtblick's rosbridge player tell ROS 2 from ROS 1 by
# its type (and would read CDR as ROS 1 without it); it is not readable through the bridge.
ROSOUT = ("/rosout", "rcl_interfaces/msg/Log")


class Payload(str):
    """A ROS message for the clients: the JSON text of its ``publish`` (the ``str`` itself, made once
    in the ROS thread) and, for CBOR subscriptions, the CBOR bytes of the same object
    (``compression: cbor``) or of ``{secs, nsecs, bytes}`` with the message's CDR bytes
    (``cbor-raw``), each encoded on first use and kept."""

    def __new__(cls, text: str, topic: str = "", msg=None):
        self = super().__new__(cls, text)
        self.topic, self.msg, self.stamp_ns, self._encoded = topic, msg, time.time_ns(), {}
        return self

    def encoded(self, compression: str) -> str | bytes:
        """What a subscription with that compression sends: this text, or binary CBOR."""
        if compression == "none":
            return self
        if compression not in self._encoded:
            if compression == "cbor":
                msg = to_cbor_values(self.msg)
            else:   # cbor-raw, as rosbridge sends it: the receive time and the serialised message
                from rclpy.serialization import serialize_message

                msg = {"secs": self.stamp_ns // 10**9, "nsecs": self.stamp_ns % 10**9,
                       "bytes": serialize_message(self.msg)}
            self._encoded[compression] = cbor2.dumps({"op": "publish", "topic": self.topic, "msg": msg})
        return self._encoded[compression]


@dataclass
class Subscription:
    throttle_s: float
    queue: collections.deque
    last_sent: float = 0.0
    flush: asyncio.TimerHandle | None = None
    pending: Payload | None = None   # newest message held back by the throttle
    compression: str = "none"        # cbor and cbor-raw: binary frames


@dataclass(eq=False)
class Client(EndpointClient):
    """A rosbridge connection: its write authentication and subscriptions by topic."""

    authenticated: bool = False
    auth_failures: int = 0
    subs: dict = field(default_factory=dict)


class Bridge(WebEndpoint):
    """The rosbridge protocol on the shared endpoint: one :class:`Client` per connection, fan-out of
    ROS messages, the display's files over HTTP."""

    client_type = Client

    def __init__(self, node: BridgeNode, loop: asyncio.AbstractEventLoop):
        settings = EndpointSettings.from_params(
            node.p, what="bridge", name="bridge", serves_page=True,
            who_may_connect="the driver display's own origin and allowed_origins may")
        super().__init__(settings, node.stats, loop, count=node.count,
                         warn=lambda text: node.get_logger().warning(text))
        self.node, self.p = node, node.p
        self.latest: dict[str, Payload] = {}    # last message per latched topic, for late subscribers
        self.dmi_dir = Path(self.p["dmi_dir"]) if self.p["dmi_dir"] else DMI_DIR
        self.token = str(self.p["write_token"])

    # -- ROS -> clients -------------------------------------------------------------------------
    def on_ros_message(self, topic: str, msg) -> None:   # rclpy's thread
        text = Payload(json.dumps({"op": "publish", "topic": topic, "msg": to_json(msg)}, allow_nan=False), topic, msg)
        self.hand_off(topic, text)

    def fan_out(self, topic: str, text: str) -> None:
        if topics.is_latched(topic):
            self.latest[topic] = text
        now = time.monotonic()
        for client in self.clients:
            sub = client.subs.get(topic)
            if sub is not None:
                self.offer(client, topic, sub, text, now)

    def offer(self, client: Client, topic: str, sub: Subscription, text: str, now: float) -> None:
        if sub.throttle_s > 0 and now - sub.last_sent < sub.throttle_s:
            sub.pending = text   # keep the newest; sent when the throttle window ends
            if sub.flush is None:
                sub.flush = self.loop.call_later(sub.throttle_s - (now - sub.last_sent), self.flush, client, topic)
            return
        sub.queue.append(text.encoded(sub.compression))   # a full queue drops its oldest message
        sub.last_sent = now
        client.wake.set()

    def flush(self, client: Client, topic: str) -> None:
        sub = client.subs.get(topic)
        if sub is None:
            return
        sub.flush = None
        if sub.pending is not None:
            text, sub.pending = sub.pending, None
            self.offer(client, topic, sub, text, time.monotonic())

    def outgoing(self, client: Client) -> list[collections.deque]:
        return [sub.queue for sub in list(client.subs.values())]

    # -- clients -> bridge ------------------------------------------------------------------------
    async def error(self, client: Client, message: str, request_id=None) -> None:
        """A ``status`` error reply, with the request's ``id`` when it had one."""
        obj = {"op": "status", "level": "error", "msg": message}
        if request_id is not None:
            obj["id"] = request_id
        await self.send_json(client, obj)

    async def handle(self, client: Client, raw) -> None:
        if not await self.within_limits(client, raw):
            return
        try:
            req = msg_json.loads_strict(raw)
        except ValueError as exc:   # also UnicodeDecodeError, NaN, deep nesting, lone surrogates
            return await self.error(client, f"not valid JSON: {exc}")
        if not isinstance(req, dict) or not isinstance(req.get("op"), str):
            return await self.error(client, "a request must be a JSON object with a string field 'op'")
        op, req_id = req["op"], req.get("id")
        if req_id is not None and not (isinstance(req_id, str) and len(req_id) <= MAX_ID_CHARS or
                                       isinstance(req_id, int) and not isinstance(req_id, bool)
                                       and abs(req_id) < 2**53):
            return await self.error(client, f"id must be a string of at most {MAX_ID_CHARS} characters "
                                            f"(or an integer), got {type(req_id).__name__}")
        handler = {"subscribe": self.op_subscribe, "unsubscribe": self.op_unsubscribe,
                   "advertise": self.op_advertise, "unadvertise": self.op_unadvertise,
                   "publish": self.op_publish, "call_service": self.op_call_service, "auth": self.op_auth}.get(op)
        if handler is None:
            return await self.error(client, f"unknown op {op[:64]!r} (supported: subscribe, unsubscribe, advertise, "
                                            f"unadvertise, publish, call_service, auth)", req_id)
        await self.dispatch(client, op, lambda: handler(client, req, req_id), req_id)

    def _check_type(self, topic: str, req: dict) -> str | None:
        given = req.get("type")
        if given in (None, ""):
            return None
        try:
            if normalise_type(str(given)) != TOPIC_TYPES[topic]:
                return f"topic {topic} has type {TOPIC_TYPES[topic]}, not {given}"
        except ValueError as exc:
            return str(exc)
        return None

    async def op_subscribe(self, client: Client, req: dict, req_id) -> None:
        topic = req.get("topic")
        if not isinstance(topic, str) or topic not in self.node.readable:
            return await self.error(client, f"topic {topic!r} is not readable through the bridge "
                                            f"(readable: {', '.join(sorted(self.node.readable))})", req_id)
        problem = self._check_type(topic, req)
        if problem:
            return await self.error(client, problem, req_id)
        throttle = req.get("throttle_rate", 0) or 0
        queue = req.get("queue_length", 0) or 0
        if isinstance(throttle, bool) or not isinstance(throttle, (int, float)) or not math.isfinite(throttle) \
                or not 0 <= throttle <= MAX_THROTTLE_MS:
            return await self.error(client, f"throttle_rate must be a number of milliseconds in "
                                            f"[0, {MAX_THROTTLE_MS}], got {str(throttle)[:40]}", req_id)
        if isinstance(queue, bool) or not isinstance(queue, int) or queue < 0:
            return await self.error(client, "queue_length must be an integer >= 0", req_id)
        compression = req.get("compression")
        if compression is not None and compression not in COMPRESSIONS:
            return await self.error(client, f"compression {str(compression)[:40]!r} is not supported (supported: "
                                            f"{', '.join(COMPRESSIONS)})", req_id)
        depth = min(queue or 10, int(self.p["max_queue_length"]))
        old = client.subs.get(topic)
        if old is not None and old.flush is not None:
            old.flush.cancel()
        sub = Subscription(throttle_s=float(throttle) / 1000.0, queue=collections.deque(maxlen=depth),
                           compression=compression or "none")
        client.subs[topic] = sub
        self.node.ensure_subscription(topic, self.on_ros_message)
        if topic in self.latest:
            self.offer(client, topic, sub, self.latest[topic], time.monotonic())

    async def op_unsubscribe(self, client: Client, req: dict, req_id) -> None:
        topic = req.get("topic")
        sub = client.subs.pop(topic, None) if isinstance(topic, str) else None
        if sub is None:
            return await self.error(client, f"not subscribed to {req.get('topic')!r}", req_id)
        if sub.flush is not None:
            sub.flush.cancel()

    def _writable(self, topic, client: Client | None = None) -> str | None:
        if not isinstance(topic, str) or topic not in self.node.writable:
            return (f"topic {str(topic)[:80]!r} is not writable through the bridge (consumers are read-only; "
                    f"writable: {', '.join(sorted(self.node.writable)) or 'none'})")
        if client is not None and self.token and not client.authenticated:
            return (f"topic {topic} needs authentication: send {{\"op\": \"auth\", \"mac\": TOKEN}} first "
                    f"(the bridge's write_token)")
        return None

    async def op_auth(self, client: Client, req: dict, req_id) -> None:
        if not self.token:
            return await self.send_json(client, {"op": "status", "level": "info",
                                                 "msg": "no authentication needed (the bridge has no write_token)"})
        if client.auth_failures >= MAX_AUTH_FAILURES:
            return await self.error(client, f"authentication refused: {MAX_AUTH_FAILURES} wrong tokens on this "
                                            f"connection", req_id)
        given = req.get("mac", req.get("token"))
        if isinstance(given, str) and hmac.compare_digest(given.encode(), self.token.encode()):
            client.authenticated = True
            return await self.send_json(client, {"op": "status", "level": "info", "msg": "authenticated"})
        client.auth_failures += 1
        self.stats.auth_failures += 1
        await self.error(client, "authentication failed: wrong token", req_id)

    async def op_advertise(self, client: Client, req: dict, req_id) -> None:
        topic = req.get("topic")
        problem = self._writable(topic, client) or self._check_type(topic, req)
        if problem:
            return await self.error(client, problem, req_id)
        self.node.publisher(topic)

    async def op_unadvertise(self, client: Client, req: dict, req_id) -> None:
        problem = self._writable(req.get("topic"))
        if problem:
            return await self.error(client, problem, req_id)

    async def op_publish(self, client: Client, req: dict, req_id) -> None:
        topic = req.get("topic")
        problem = self._writable(topic, client) or self._check_type(topic, req)
        if problem:
            return await self.error(client, problem, req_id)
        try:
            msg = from_json(message_class(TOPIC_TYPES[topic]), req.get("msg", {}))
        except MessageFieldError as exc:
            return await self.error(client, f"publish to {topic}: {exc}", req_id)
        self.node.publisher(topic).publish(msg)

    async def op_call_service(self, client: Client, req: dict, req_id) -> None:
        service = req.get("service")
        if not isinstance(service, str) or len(service) > 256:
            return await self.error(client, "call_service needs a field 'service', a service name", req_id)
        values, ok = None, True
        if service in ("/rosapi/topics", "/rosapi/topics_and_raw_types"):
            names = sorted(self.node.readable | self.node.writable)
            values = {"topics": names, "types": [TOPIC_TYPES[t] for t in names]}
            if service == "/rosapi/topics_and_raw_types":
                values["topics"].append(ROSOUT[0])
                values["types"].append(ROSOUT[1])
                values["typedefs_full_text"] = [msg_defs.full_text(t) for t in values["types"]]
        elif service == "/rosapi/get_time":
            ns = self.node.get_clock().now().nanoseconds
            values = {"time": {"sec": ns // 10**9, "nanosec": ns % 10**9}}
        else:
            ok = False
            values = (f"service {service[:80]!r} is not available (the stack offers /rosapi/topics, "
                      f"/rosapi/topics_and_raw_types, /rosapi/get_time)")
        obj = {"op": "service_response", "service": service, "values": values, "result": ok}
        if req_id is not None:
            obj["id"] = req_id
        await self.send_json(client, obj)

    # -- connections and HTTP ---------------------------------------------------------------------
    async def on_connect(self, client: Client, slot: Slot) -> None:
        client.authenticated = slot.authenticated

    def forget(self, client: Client) -> None:
        for sub in client.subs.values():
            if sub.flush is not None:
                sub.flush.cancel()

    def content_security_policy(self, host: str | None) -> str:
        return CSP.format(ws=f" ws://{host}" if host else "")

    def check_handshake(self, request) -> HandshakeVerdict:
        """A ``?token=`` on the URL: right, the connection may publish; wrong, HTTP 403."""
        query = urllib.parse.parse_qs(urllib.parse.urlsplit(request.path).query)
        if self.token and "token" in query:
            if not hmac.compare_digest(query["token"][0].encode(), self.token.encode()):
                self.stats.auth_failures += 1
                return HandshakeVerdict.refuse(HTTPStatus.FORBIDDEN, "forbidden: wrong token")
            return HandshakeVerdict(authenticated=True)
        return HandshakeVerdict()

    def http_reply(self, request, host: str | None):
        """The driver display's files (and roslibjs); 404 for anything else."""
        path = urllib.parse.urlsplit(request.path).path
        if len(path) > MAX_PATH_CHARS or "\x00" in path or "\\" in path:
            return self.refuse(host, HTTPStatus.NOT_FOUND, "not found")
        rel = "index.html" if path in ("/", "") else path.lstrip("/")
        try:
            if rel == "roslib.min.js":
                target = Path(self.p["roslibjs_file"]) if self.p["roslibjs_file"] else ROSLIBJS
                if not target.is_file():
                    return self.refuse(host, HTTPStatus.NOT_FOUND, f"roslibjs not installed at {target}: run "
                                                                   f"scripts/setup.sh")
            else:
                target = (self.dmi_dir / rel).resolve()
                if self.dmi_dir.resolve() not in target.parents or not target.is_file():
                    return self.refuse(host, HTTPStatus.NOT_FOUND, f"not found: {path[:80]}")
            body = target.read_bytes()
        except (OSError, ValueError):   # a name too long, not a name: nothing the display has
            return self.refuse(host, HTTPStatus.NOT_FOUND, f"not found: {path[:80]}")
        ctype = mimetypes.guess_type(target.name)[0] or "application/octet-stream"
        return self.respond(host, HTTPStatus.OK, body, ctype)


async def _serve(node: BridgeNode, stop: asyncio.Event) -> None:
    bridge = Bridge(node, asyncio.get_running_loop())

    def listening() -> None:
        node.get_logger().info(f"rosbridge v2 on ws://{node.p['host']}:{node.p['port']}, driver display on "
                               f"http://{node.p['host']}:{node.p['port']}/")
        if not bridge.token and node.writable and str(node.p["host"]).strip("[]") not in LOOPBACK_NAMES:
            node.get_logger().warning(f"listening beyond loopback ({node.p['host']}) with no write_token: any "
                                      f"client that reaches the port may publish {', '.join(sorted(node.writable))}")
        print(f"rosbridge: listening on ws://{node.p['host']}:{node.p['port']}", flush=True)

    await bridge.serve(stop, on_listening=listening)


def main() -> int:
    return serve_beside_asyncio(BridgeNode, _serve)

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

Threads: rclpy spins in its own thread; the websocket server runs on asyncio in the main thread.
A ROS message is converted to JSON once in the ROS thread, then handed to asyncio through a
bounded hand-off (``handoff_queue`` stream messages, the newest of each latched topic; the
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
import threading
import time
import urllib.parse
from dataclasses import dataclass, field
from http import HTTPStatus
from pathlib import Path

import cbor2

from train_advisory.io import topics
from train_advisory.io.resources import dmi_dir
from train_advisory.io.web_policy import (
    LOOPBACK_NAMES,
    SECURITY_HEADERS,
    TOPIC_TYPES,
    WILDCARD_HOSTS,
    host_list_problem,
    host_problem,
    int_at_least,
    is_connection_closed,
    normalise_origin,
    one_header,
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
class Stats:
    """The bridge's counts, published on /diagnostics."""

    clients: int = 0
    callback_errors: int = 0      # a ROS callback (subscription, timer) raised: logged, the thread goes on
    ros_thread_errors: int = 0    # the executor itself raised: logged, spinning resumes
    handoff_dropped: int = 0      # stream messages dropped as the asyncio side fell behind
    request_errors: int = 0       # a request that raised inside the bridge (answered with an error)
    refused_origin: int = 0
    refused_host: int = 0
    refused_full: int = 0
    auth_failures: int = 0
    last_error: str = ""

    def values(self) -> dict[str, str]:
        return {k: str(v) for k, v in self.__dict__.items()}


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
class Client:
    ws: object
    cid: int
    tokens: float
    stamp: float
    authenticated: bool = False
    auth_failures: int = 0
    subs: dict = field(default_factory=dict)
    wake: asyncio.Event = field(default_factory=asyncio.Event)
    last_rate_error: float = 0.0


@dataclass(eq=False)
class Slot:
    """An admitted connection, from its handshake on: which origin it counts against."""

    origin: str            # "" for a client without an Origin
    display: bool          # the bridge's own origin: the driver display
    authenticated: bool    # a right ?token= on the URL


class Bridge:
    """The websocket side: one :class:`Client` per connection, fan-out of ROS messages."""

    def __init__(self, node: BridgeNode, loop: asyncio.AbstractEventLoop):
        self.node, self.loop = node, loop
        self.p = node.p
        self.stats = node.stats
        self.clients: set[Client] = set()
        self.slots: dict[object, Slot] = {}   # connection -> its slot, from the handshake until it ends
        self.latest: dict[str, Payload] = {}    # last message per latched topic, for late subscribers
        self.next_id = 0
        self.dmi_dir = Path(self.p["dmi_dir"]) if self.p["dmi_dir"] else DMI_DIR
        self.port = int(self.p["port"])
        bound = str(self.p["host"]).strip().lower().strip("[]")
        self.any_interface = bound in WILDCARD_HOSTS
        self.host_names = LOOPBACK_NAMES | {h.lower() for h in self.p["allowed_hosts"]} | \
            (set() if self.any_interface else {bound})
        self.allowed_origins = {normalise_origin(o) for o in self.p["allowed_origins"]}
        self.token = str(self.p["write_token"])
        # the hand-off from rclpy's thread: stream messages in order (bounded), the newest per latched topic
        self.handoff: collections.deque = collections.deque(maxlen=int(self.p["handoff_queue"]))
        self.handoff_latched: dict[str, str] = {}
        self.handoff_lock = threading.Lock()
        self.drain_scheduled = False

    # -- ROS -> clients -------------------------------------------------------------------------
    def on_ros_message(self, topic: str, msg) -> None:   # rclpy's thread
        text = Payload(json.dumps({"op": "publish", "topic": topic, "msg": to_json(msg)}, allow_nan=False), topic, msg)
        with self.handoff_lock:
            if topics.is_latched(topic):
                self.handoff_latched[topic] = text
            else:
                if len(self.handoff) == self.handoff.maxlen:
                    self.stats.handoff_dropped += 1
                self.handoff.append((topic, text))
            if self.drain_scheduled:
                return
            self.drain_scheduled = True
        try:
            self.loop.call_soon_threadsafe(self.drain)
        except RuntimeError:   # the loop is closed: shutting down
            pass

    def drain(self) -> None:
        with self.handoff_lock:
            latched, self.handoff_latched = self.handoff_latched, {}
            stream = list(self.handoff)
            self.handoff.clear()
            self.drain_scheduled = False
        for topic, text in [*latched.items(), *stream]:
            try:
                self.fan_out(topic, text)
            except Exception as exc:  # noqa: BLE001 - one message must not stop the others
                self.node.count("callback_errors", f"fan-out of {topic}: {type(exc).__name__}: {exc}")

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

    async def sender(self, client: Client) -> None:
        while True:
            await client.wake.wait()
            client.wake.clear()
            while True:
                batch = [sub.queue.popleft() for sub in list(client.subs.values()) if sub.queue]
                if not batch:
                    break
                for text in batch:
                    await client.ws.send(text)

    # -- clients -> bridge ------------------------------------------------------------------------
    async def reply(self, client: Client, obj: dict) -> None:
        await client.ws.send(json.dumps(obj, allow_nan=False))

    async def error(self, client: Client, message: str, req_id=None) -> None:
        obj = {"op": "status", "level": "error", "msg": message}
        if req_id is not None:
            obj["id"] = req_id
        await self.reply(client, obj)

    def take_token(self, client: Client) -> bool:
        now = time.monotonic()
        rate = float(self.p["max_messages_per_s"])
        client.tokens = min(rate, client.tokens + (now - client.stamp) * rate)
        client.stamp = now
        if client.tokens < 1.0:
            return False
        client.tokens -= 1.0
        return True

    async def handle(self, client: Client, raw) -> None:
        size = len(raw.encode("utf-8", "surrogatepass") if isinstance(raw, str) else raw)
        if size > int(self.p["max_frame_bytes"]):
            return await self.error(client, f"frame of {size} bytes is over the limit of "
                                            f"{self.p['max_frame_bytes']} bytes")
        if not self.take_token(client):
            now = time.monotonic()
            if now - client.last_rate_error > 1.0:   # one error a second, not one per dropped request
                client.last_rate_error = now
                await self.error(client, f"rate limit: more than {self.p['max_messages_per_s']:g} requests "
                                         f"per second; requests dropped")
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
        try:
            await handler(client, req, req_id)
        except Exception as exc:  # noqa: BLE001 - a request the checks missed: answered, the connection stays
            if is_connection_closed(exc):
                raise
            self.node.count("request_errors", f"client {client.cid} op {op}: {type(exc).__name__}: {exc}")
            await self.error(client, f"{op} failed in the bridge: {type(exc).__name__}", req_id)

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
            return await self.reply(client, {"op": "status", "level": "info",
                                             "msg": "no authentication needed (the bridge has no write_token)"})
        if client.auth_failures >= MAX_AUTH_FAILURES:
            return await self.error(client, f"authentication refused: {MAX_AUTH_FAILURES} wrong tokens on this "
                                            f"connection", req_id)
        given = req.get("mac", req.get("token"))
        if isinstance(given, str) and hmac.compare_digest(given.encode(), self.token.encode()):
            client.authenticated = True
            return await self.reply(client, {"op": "status", "level": "info", "msg": "authenticated"})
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
        await self.reply(client, obj)

    # -- connections and HTTP ---------------------------------------------------------------------
    async def serve_client(self, ws) -> None:
        rate = float(self.p["max_messages_per_s"])
        self.next_id += 1
        slot = self.slots.get(ws) or Slot(origin="", display=False, authenticated=False)
        client = Client(ws=ws, cid=self.next_id, tokens=rate, stamp=time.monotonic(),
                        authenticated=slot.authenticated)
        self.clients.add(client)
        self.stats.clients = len(self.clients)
        sender = asyncio.create_task(self.sender(client))
        try:
            async for raw in ws:
                await self.handle(client, raw)
        except Exception as exc:  # noqa: BLE001 - one client's failure must not reach the others
            if not is_connection_closed(exc):
                self.node.get_logger().warning(f"client {client.cid}: {type(exc).__name__}: {exc}")
        finally:
            sender.cancel()
            for sub in client.subs.values():
                if sub.flush is not None:
                    sub.flush.cancel()
            self.clients.discard(client)
            self.slots.pop(ws, None)
            self.stats.clients = len(self.clients)

    def _host_problem(self, header: str | None) -> str | None:
        """Why a Host header does not name this bridge (DNS rebinding: a page's own name pointed here)."""
        return host_problem(header, self.port, self.host_names, self.any_interface, "bridge")

    def _admit(self, connection, origin: str, display: bool) -> str | None:
        """Why a websocket may not have a slot now (None: admitted; counted from now)."""
        from websockets.protocol import State

        for conn in [c for c in self.slots if c.state is State.CLOSED]:   # handshakes that failed later
            del self.slots[conn]
        total = len(self.slots)
        limit = int(self.p["max_clients"]) + (int(self.p["reserved_display_slots"]) if display else 0)
        if total >= limit:
            return f"too many clients ({total})"
        same = sum(1 for s in self.slots.values() if s.origin == origin)
        if same >= int(self.p["max_clients_per_origin"]):
            return f"too many clients from {'origin ' + origin if origin else 'clients without an Origin'} ({same})"
        return None

    def process_request(self, connection, request):
        """The HTTP side of the port: the websocket handshake's checks, and the display's files."""
        from websockets.datastructures import Headers
        from websockets.http11 import Response

        host = one_header(request.headers, "Host")

        def respond(status: HTTPStatus, body: bytes, ctype: str = "text/plain; charset=utf-8"):
            headers = Headers([("Content-Type", ctype), ("Content-Length", str(len(body))),
                               ("Cache-Control", "no-cache"), ("Connection", "close"), *SECURITY_HEADERS])
            ws_self = f" ws://{host}" if host and self._host_problem(host) is None else ""
            headers["Content-Security-Policy"] = CSP.format(ws=ws_self)
            return Response(status.value, status.phrase, headers, body)

        problem = self._host_problem(host)
        if problem:
            self.stats.refused_host += 1
            return respond(HTTPStatus.FORBIDDEN, f"forbidden: {problem}\n".encode())
        if (one_header(request.headers, "Upgrade") or "").lower() == "websocket":
            origins = request.headers.get_all("Origin")
            origin, display = "", False
            if len(origins) > 1:
                self.stats.refused_origin += 1
                return respond(HTTPStatus.FORBIDDEN, b"forbidden: more than one Origin header\n")
            if origins:
                given = origins[0].strip()
                origin = normalise_origin(given) or given[:80]
                display = origin == normalise_origin(f"http://{host}")
                if not display and origin not in self.allowed_origins:
                    self.stats.refused_origin += 1
                    return respond(HTTPStatus.FORBIDDEN, f"forbidden: origin {given[:80]!r} may not connect (the "
                                                         f"driver display's own origin and allowed_origins may)\n"
                                   .encode())
            authenticated = False
            query = urllib.parse.parse_qs(urllib.parse.urlsplit(request.path).query)
            if self.token and "token" in query:
                if not hmac.compare_digest(query["token"][0].encode(), self.token.encode()):
                    self.stats.auth_failures += 1
                    return respond(HTTPStatus.FORBIDDEN, b"forbidden: wrong token\n")
                authenticated = True
            full = self._admit(connection, origin, display)
            if full:
                self.stats.refused_full += 1
                return respond(HTTPStatus.SERVICE_UNAVAILABLE, f"{full}\n".encode())
            self.slots[connection] = Slot(origin=origin, display=display, authenticated=authenticated)
            return None
        path = urllib.parse.urlsplit(request.path).path
        if len(path) > MAX_PATH_CHARS or "\x00" in path or "\\" in path:
            return respond(HTTPStatus.NOT_FOUND, b"not found\n")
        rel = "index.html" if path in ("/", "") else path.lstrip("/")
        try:
            if rel == "roslib.min.js":
                target = Path(self.p["roslibjs_file"]) if self.p["roslibjs_file"] else ROSLIBJS
                if not target.is_file():
                    return respond(HTTPStatus.NOT_FOUND, f"roslibjs not installed at {target}: run scripts/setup.sh\n"
                                                         .encode())
            else:
                target = (self.dmi_dir / rel).resolve()
                if self.dmi_dir.resolve() not in target.parents or not target.is_file():
                    return respond(HTTPStatus.NOT_FOUND, f"not found: {path[:80]}\n".encode())
            body = target.read_bytes()
        except (OSError, ValueError):   # a name too long, not a name: nothing the display has
            return respond(HTTPStatus.NOT_FOUND, f"not found: {path[:80]}\n".encode())
        ctype = mimetypes.guess_type(target.name)[0] or "application/octet-stream"
        return respond(HTTPStatus.OK, body, ctype)


async def _serve(node: BridgeNode, stop: asyncio.Event) -> None:
    from websockets.asyncio.server import serve

    bridge = Bridge(node, asyncio.get_running_loop())
    limit = int(node.p["max_frame_bytes"])
    async with serve(bridge.serve_client, node.p["host"], int(node.p["port"]), process_request=bridge.process_request,
                     max_size=max(4 * limit, 1 << 20), ping_interval=20, ping_timeout=20):
        node.get_logger().info(f"rosbridge v2 on ws://{node.p['host']}:{node.p['port']}, driver display on "
                               f"http://{node.p['host']}:{node.p['port']}/")
        if not bridge.token and node.writable and str(node.p["host"]).strip("[]") not in LOOPBACK_NAMES:
            node.get_logger().warning(f"listening beyond loopback ({node.p['host']}) with no write_token: any "
                                      f"client that reaches the port may publish {', '.join(sorted(node.writable))}")
        print(f"rosbridge: listening on ws://{node.p['host']}:{node.p['port']}", flush=True)
        await stop.wait()


def main() -> int:
    return serve_beside_asyncio(BridgeNode, _serve)

"""The Foxglove WebSocket endpoint: the stack's topics for Foxglove and Lichtblick, in the
``foxglove.websocket.v1`` protocol, with each topic's ``ros2msg`` schema and its messages as the
CDR bytes DDS carried (nothing converted on the way).

Why our own and not the ``foxglove-sdk`` wheel: 0.30.3 installs and runs here (Python 3.11), but
its server (a) speaks only the newer ``foxglove.sdk.v1`` subprotocol and refuses a client that
offers ``foxglove.websocket.v1`` (HTTP 400), which Lichtblick and the ``@foxglove/ws-protocol``
clients speak; and (b) accepts any ``Origin`` and any ``Host``, with no hook to refuse one, so any
web page a user of the machine opened could read the stack's topics (and a DNS-rebound name
would reach it too). The server side of the protocol that a read-only endpoint needs is small:

- on connect, ``serverInfo`` (no capabilities: clients cannot publish, call services or set
  parameters) and one ``advertise`` with a channel per allowed topic:
  ``{id, topic, encoding: "cdr", schemaName: "pkg/msg/Name", schemaEncoding: "ros2msg", schema}``
  (the full text from :mod:`train_advisory.ros.msg_defs`);
- ``subscribe`` (``subscriptions: [{id, channelId}]``) and ``unsubscribe`` (``subscriptionIds``);
- message data as binary frames: opcode ``0x01``, the subscription id (uint32 LE), the receive
  time (uint64 LE, nanoseconds since the epoch), then the serialised message (CDR with its
  encapsulation header, as rclpy's raw subscription gives it);
- ``status`` (level 2, error) for anything not understood; the connection stays.

Who may connect, as for the rosbridge endpoint (:mod:`train_advisory.ros.bridge_node`, whose
checks this uses): bound to 127.0.0.1 by default; the ``Host`` must name this machine (a
DNS-rebound name is refused with HTTP 403); a browser's ``Origin`` must be one of
``allowed_origins`` (this endpoint serves no page of its own, so with none set every browser page
is refused); clients without an ``Origin`` (tools, native clients) are accepted. ``null`` and
``file://`` — what a page loaded from a local file sends, as a desktop build of a viewer may, but
also what a sandboxed iframe of any web page sends — are refused unless ``allow_null_origin``.
Connections: ``max_clients`` and ``max_clients_per_origin`` (HTTP 503 beyond). Requests:
``max_frame_bytes`` and ``max_messages_per_s`` per client, answered with a status error beyond.

Threads and queues: rclpy spins in its own thread with one raw subscription per topic that some
client subscribes to (created on the first subscribe); a message goes to asyncio through a bounded
hand-off (``handoff_queue``; the newest of each latched topic always) and into a bounded queue per
client and subscription (``queue_length``: a slow client loses its oldest messages, never blocks
the others). The newest message of each latched topic is kept for clients that subscribe later.
Counts are on ``/diagnostics`` (``train_advisory/foxglove``).
"""

from __future__ import annotations

import asyncio
import collections
import json
import struct
import sys
import threading
import time
from dataclasses import dataclass, field
from http import HTTPStatus

from train_advisory.io import topics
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
    serve_beside_asyncio,
)

SUBPROTOCOL = "foxglove.websocket.v1"
OP_MESSAGE_DATA = 0x01
STATUS_INFO, STATUS_WARNING, STATUS_ERROR = 0, 1, 2
MAX_SUBSCRIPTION_ID = 2**32 - 1

PARAMS = {
    "host": ParameterSpec("127.0.0.1", "address to bind (127.0.0.1: this machine only)"),
    "port": ParameterSpec(8765, "Foxglove WebSocket port (Foxglove's default 8765)"),
    "topics": ParameterSpec(list(topics.BRIDGE_READABLE), "topics offered as channels (read-only)",
                            check=topic_list_problem),
    "max_frame_bytes": ParameterSpec(65536, "largest request accepted; larger ones get a status error",
                                     check=int_at_least(256)),
    "max_messages_per_s": ParameterSpec(50.0, "requests per second per client (burst of as many)", low=0.1),
    "max_clients": ParameterSpec(32, "connections at once; more are refused with HTTP 503", check=int_at_least(1)),
    "max_clients_per_origin": ParameterSpec(32, "connections at once from one origin (clients without an Origin "
                                                "count as one); more are refused with HTTP 503",
                                            check=int_at_least(1)),
    "allowed_origins": ParameterSpec([], "browser origins (https://app.foxglove.dev, http://host:port) that may "
                                         "connect; every other page is refused with HTTP 403",
                                    check=origin_list_problem),
    "allowed_hosts": ParameterSpec([], "Host names accepted besides 127.0.0.1, localhost, ::1 and the bound address",
                                   check=host_list_problem),
    "allow_null_origin": ParameterSpec(False, "also accept 'Origin: null' and 'Origin: file://', what an app whose "
                                              "page is a local file (a desktop build) may send; a sandboxed iframe "
                                              "of any web page sends null too: off unless that app needs it"),
    "queue_length": ParameterSpec(100, "messages queued per client and subscription; a slow client loses its oldest",
                                  check=int_at_least(1)),
    "handoff_queue": ParameterSpec(1000, "ROS messages waiting for the websocket side; beyond it the oldest stream "
                                         "messages are dropped and counted", check=int_at_least(1)),
    "diagnostics_period_s": ParameterSpec(2.0, "period of the endpoint's status on /diagnostics", low=0.1),
}


@dataclass
class Stats:
    """The endpoint's counts, published on /diagnostics."""

    clients: int = 0
    callback_errors: int = 0
    ros_thread_errors: int = 0
    handoff_dropped: int = 0
    request_errors: int = 0
    refused_origin: int = 0
    refused_host: int = 0
    refused_full: int = 0
    last_error: str = ""

    def values(self) -> dict[str, str]:
        return {k: str(v) for k, v in self.__dict__.items()}


@dataclass(frozen=True)
class Channel:
    id: int
    topic: str
    type: str
    schema: str

    def advertisement(self) -> dict:
        return {"id": self.id, "topic": self.topic, "encoding": "cdr", "schemaName": self.type,
                "schemaEncoding": "ros2msg", "schema": self.schema}


class FoxgloveNode(EndpointNode):
    """The ROS side: raw (CDR) subscriptions to the offered topics, created on demand."""

    def __init__(self, **kwargs):
        super().__init__("foxglove", PARAMS, Stats(), "train_advisory/foxglove", raw=True, **kwargs)


@dataclass(eq=False)
class Client:
    ws: object
    cid: int
    tokens: float
    stamp: float
    subs: dict = field(default_factory=dict)          # subscription id -> channel id
    by_channel: dict = field(default_factory=dict)    # channel id -> subscription id
    queues: dict = field(default_factory=dict)        # subscription id -> deque of frames
    wake: asyncio.Event = field(default_factory=asyncio.Event)
    last_rate_error: float = 0.0


class FoxgloveServer:
    """The websocket side: the protocol, the handshake's checks, fan-out of CDR messages."""

    def __init__(self, node: FoxgloveNode, loop: asyncio.AbstractEventLoop):
        self.node, self.loop, self.p, self.stats = node, loop, node.p, node.stats
        self.channels = {i: Channel(i, t, TOPIC_TYPES[t], msg_defs.full_text(TOPIC_TYPES[t]))
                         for i, t in enumerate(self.p["topics"], start=1)}
        self.channel_of = {c.topic: c.id for c in self.channels.values()}
        self.clients: set[Client] = set()
        self.slots: dict[object, str] = {}      # connection -> its origin ("" without one)
        self.latest: dict[str, tuple[int, bytes]] = {}   # latched topic -> (receive ns, CDR)
        self.next_id = 0
        self.session_id = str(time.time_ns())
        self.port = int(self.p["port"])
        bound = str(self.p["host"]).strip().lower().strip("[]")
        self.any_interface = bound in WILDCARD_HOSTS
        self.host_names = LOOPBACK_NAMES | {h.lower() for h in self.p["allowed_hosts"]} | \
            (set() if self.any_interface else {bound})
        self.allowed_origins = {normalise_origin(o) for o in self.p["allowed_origins"]}
        self.handoff: collections.deque = collections.deque(maxlen=int(self.p["handoff_queue"]))
        self.handoff_latched: dict[str, tuple[int, bytes]] = {}
        self.handoff_lock = threading.Lock()
        self.drain_scheduled = False

    # -- ROS -> clients -------------------------------------------------------------------------
    def on_ros_message(self, topic: str, data: bytes) -> None:   # rclpy's thread
        item = (time.time_ns(), bytes(data))
        with self.handoff_lock:
            if topics.is_latched(topic):
                self.handoff_latched[topic] = item
            else:
                if len(self.handoff) == self.handoff.maxlen:
                    self.stats.handoff_dropped += 1
                self.handoff.append((topic, item))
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
        for topic, item in [*latched.items(), *stream]:
            try:
                if topics.is_latched(topic):
                    self.latest[topic] = item
                channel = self.channel_of[topic]
                for client in self.clients:
                    sid = client.by_channel.get(channel)
                    if sid is not None:
                        self.offer(client, sid, item)
            except Exception as exc:  # noqa: BLE001 - one message must not stop the others
                self.node.count("callback_errors", f"fan-out of {topic}: {type(exc).__name__}: {exc}")

    @staticmethod
    def frame(sid: int, item: tuple[int, bytes]) -> bytes:
        stamp, payload = item
        return struct.pack("<BIQ", OP_MESSAGE_DATA, sid, stamp) + payload

    def offer(self, client: Client, sid: int, item: tuple[int, bytes]) -> None:
        client.queues[sid].append(self.frame(sid, item))   # a full queue drops its oldest frame
        client.wake.set()

    async def sender(self, client: Client) -> None:
        while True:
            await client.wake.wait()
            client.wake.clear()
            while True:
                batch = [q.popleft() for q in list(client.queues.values()) if q]
                if not batch:
                    break
                for data in batch:
                    await client.ws.send(data)

    # -- clients -> server ----------------------------------------------------------------------
    async def send_json(self, client: Client, obj: dict) -> None:
        await client.ws.send(json.dumps(obj, allow_nan=False))

    async def status(self, client: Client, message: str, level: int = STATUS_ERROR) -> None:
        await self.send_json(client, {"op": "status", "level": level, "message": message})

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
            return await self.status(client, f"frame of {size} bytes is over the limit of "
                                             f"{self.p['max_frame_bytes']} bytes")
        if not self.take_token(client):
            now = time.monotonic()
            if now - client.last_rate_error > 1.0:
                client.last_rate_error = now
                await self.status(client, f"rate limit: more than {self.p['max_messages_per_s']:g} requests per "
                                          f"second; requests dropped")
            return
        if isinstance(raw, bytes):
            return await self.status(client, "binary client messages are not supported: this endpoint is read-only "
                                             "(no clientPublish capability)")
        try:
            req = msg_json.loads_strict(raw)
        except ValueError as exc:
            return await self.status(client, f"not valid JSON: {exc}")
        if not isinstance(req, dict) or not isinstance(req.get("op"), str):
            return await self.status(client, "a request must be a JSON object with a string field 'op'")
        op = req["op"]
        handler = {"subscribe": self.op_subscribe, "unsubscribe": self.op_unsubscribe}.get(op)
        if handler is None:
            return await self.status(client, f"op {op[:64]!r} is not supported (this endpoint is read-only: "
                                             f"subscribe, unsubscribe)")
        try:
            await handler(client, req)
        except Exception as exc:  # noqa: BLE001 - a request the checks missed: answered, the connection stays
            if is_connection_closed(exc):
                raise
            self.node.count("request_errors", f"client {client.cid} op {op}: {type(exc).__name__}: {exc}")
            await self.status(client, f"{op} failed in the server: {type(exc).__name__}")

    async def op_subscribe(self, client: Client, req: dict) -> None:
        subs = req.get("subscriptions")
        if not isinstance(subs, list):
            return await self.status(client, "subscribe needs 'subscriptions': a list of {id, channelId}")
        for sub in subs:
            sid = sub.get("id") if isinstance(sub, dict) else None
            channel = sub.get("channelId") if isinstance(sub, dict) else None
            if not _uint32(sid) or not _uint32(channel):
                await self.status(client, f"a subscription needs integer 'id' and 'channelId' in [0, 2^32), got "
                                          f"{str(sub)[:80]}")
                continue
            if channel not in self.channels:
                await self.status(client, f"channel {channel} is not advertised (channels: "
                                          f"{', '.join(str(c) for c in self.channels)})")
                continue
            if sid in client.subs:
                await self.status(client, f"subscription id {sid} is already in use on this connection")
                continue
            if channel in client.by_channel:
                await self.status(client, f"already subscribed to channel {channel} (subscription "
                                          f"{client.by_channel[channel]})")
                continue
            client.subs[sid], client.by_channel[channel] = channel, sid
            client.queues[sid] = collections.deque(maxlen=int(self.p["queue_length"]))
            topic = self.channels[channel].topic
            self.node.ensure_subscription(topic, self.on_ros_message)
            if topic in self.latest:
                self.offer(client, sid, self.latest[topic])

    async def op_unsubscribe(self, client: Client, req: dict) -> None:
        ids = req.get("subscriptionIds")
        if not isinstance(ids, list):
            return await self.status(client, "unsubscribe needs 'subscriptionIds': a list of subscription ids")
        for sid in ids:
            if not _uint32(sid) or sid not in client.subs:
                await self.status(client, f"no subscription {str(sid)[:40]} on this connection", STATUS_WARNING)
                continue
            channel = client.subs.pop(sid)
            client.by_channel.pop(channel, None)
            client.queues.pop(sid, None)

    # -- connections and the handshake ----------------------------------------------------------
    async def serve_client(self, ws) -> None:
        self.next_id += 1
        client = Client(ws=ws, cid=self.next_id, tokens=float(self.p["max_messages_per_s"]), stamp=time.monotonic())
        self.clients.add(client)
        self.stats.clients = len(self.clients)
        sender = asyncio.create_task(self.sender(client))
        try:
            await self.send_json(client, {"op": "serverInfo", "name": "train-advisory", "capabilities": [],
                                          "supportedEncodings": [], "metadata": {}, "sessionId": self.session_id})
            await self.send_json(client, {"op": "advertise",
                                          "channels": [c.advertisement() for c in self.channels.values()]})
            async for raw in ws:
                await self.handle(client, raw)
        except Exception as exc:  # noqa: BLE001 - one client's failure must not reach the others
            if not is_connection_closed(exc):
                self.node.get_logger().warning(f"client {client.cid}: {type(exc).__name__}: {exc}")
        finally:
            sender.cancel()
            self.clients.discard(client)
            self.slots.pop(ws, None)
            self.stats.clients = len(self.clients)

    def _host_problem(self, header: str | None) -> str | None:
        return host_problem(header, self.port, self.host_names, self.any_interface, "endpoint")

    def _admit(self, origin: str) -> str | None:
        from websockets.protocol import State

        for conn in [c for c in self.slots if c.state is State.CLOSED]:   # handshakes that failed later
            del self.slots[conn]
        if len(self.slots) >= int(self.p["max_clients"]):
            return f"too many clients ({len(self.slots)})"
        same = sum(1 for o in self.slots.values() if o == origin)
        if same >= int(self.p["max_clients_per_origin"]):
            return f"too many clients from {'origin ' + origin if origin else 'clients without an Origin'} ({same})"
        return None

    def process_request(self, connection, request):
        from websockets.datastructures import Headers
        from websockets.http11 import Response

        def respond(status: HTTPStatus, text: str):
            body = f"{text}\n".encode()
            headers = Headers([("Content-Type", "text/plain; charset=utf-8"), ("Content-Length", str(len(body))),
                               ("Cache-Control", "no-cache"), ("Connection", "close"), *SECURITY_HEADERS,
                               ("Content-Security-Policy", "default-src 'none'; frame-ancestors 'none'")])
            return Response(status.value, status.phrase, headers, body)

        problem = self._host_problem(one_header(request.headers, "Host"))
        if problem:
            self.stats.refused_host += 1
            return respond(HTTPStatus.FORBIDDEN, f"forbidden: {problem}")
        if (one_header(request.headers, "Upgrade") or "").lower() != "websocket":
            return respond(HTTPStatus.UPGRADE_REQUIRED, f"the Foxglove WebSocket endpoint of train-advisory: connect "
                                                        f"with the {SUBPROTOCOL} subprotocol")
        origins = request.headers.get_all("Origin")
        origin = ""
        if len(origins) > 1:
            self.stats.refused_origin += 1
            return respond(HTTPStatus.FORBIDDEN, "forbidden: more than one Origin header")
        if origins:
            given = origins[0].strip()
            origin = normalise_origin(given) or given[:80]
            if self.p["allow_null_origin"] and given.lower() in ("null", "file://"):
                origin = "null"
            elif origin not in self.allowed_origins:
                self.stats.refused_origin += 1
                return respond(HTTPStatus.FORBIDDEN, f"forbidden: origin {given[:80]!r} may not connect (only "
                                                     f"allowed_origins may; null and file:// with "
                                                     f"allow_null_origin)")
        offered = {p.strip() for v in request.headers.get_all("Sec-WebSocket-Protocol") for p in v.split(",")}
        if SUBPROTOCOL not in offered:
            return respond(HTTPStatus.BAD_REQUEST, f"this endpoint speaks the {SUBPROTOCOL} subprotocol only")
        full = self._admit(origin)
        if full:
            self.stats.refused_full += 1
            return respond(HTTPStatus.SERVICE_UNAVAILABLE, full)
        self.slots[connection] = origin
        return None


def _uint32(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and 0 <= value <= MAX_SUBSCRIPTION_ID


async def _serve(node: FoxgloveNode, stop: asyncio.Event) -> None:
    from websockets.asyncio.server import serve

    server = FoxgloveServer(node, asyncio.get_running_loop())
    limit = int(node.p["max_frame_bytes"])
    async with serve(server.serve_client, node.p["host"], int(node.p["port"]), process_request=server.process_request,
                     subprotocols=[SUBPROTOCOL], max_size=max(4 * limit, 1 << 20), ping_interval=20,
                     ping_timeout=20):
        url = f"ws://{node.p['host']}:{node.p['port']}"
        node.get_logger().info(f"Foxglove WebSocket ({SUBPROTOCOL}) on {url}: {len(server.channels)} channels")
        print(f"foxglove: listening on {url}", flush=True)
        await stop.wait()


def main() -> int:
    return serve_beside_asyncio(FoxgloveNode, _serve)


if __name__ == "__main__":
    sys.exit(main())

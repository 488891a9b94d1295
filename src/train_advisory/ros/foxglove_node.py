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

Who may connect, as for the rosbridge endpoint (:mod:`train_advisory.ros.bridge_node`): both are
the one websocket endpoint of :mod:`train_advisory.io.web_endpoint` (the handshake's checks, the
limits, the HTTP replies, the hand-off and the counts, without ROS), this module the Foxglove
protocol on it and the ROS side. Bound to 127.0.0.1 by default; the ``Host`` must name this machine (a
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
import struct
import sys
import time
from dataclasses import dataclass, field
from http import HTTPStatus

from train_advisory.io import topics
from train_advisory.io.web_endpoint import (
    EndpointClient,
    EndpointSettings,
    EndpointStats,
    HandshakeVerdict,
    WebEndpoint,
)
from train_advisory.io.web_policy import (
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
class Stats(EndpointStats):
    """The Foxglove endpoint's counts, published on /diagnostics: the endpoint's, no others."""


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
class Client(EndpointClient):
    """A Foxglove connection: its subscriptions, both ways, and a queue of frames per subscription."""

    subs: dict = field(default_factory=dict)          # subscription id -> channel id
    by_channel: dict = field(default_factory=dict)    # channel id -> subscription id
    queues: dict = field(default_factory=dict)        # subscription id -> deque of frames


class FoxgloveServer(WebEndpoint):
    """The Foxglove protocol on the shared endpoint: the channels, subscriptions, fan-out of CDR messages."""

    client_type = Client

    def __init__(self, node: FoxgloveNode, loop: asyncio.AbstractEventLoop | None):
        settings = EndpointSettings.from_params(
            node.p, what="endpoint", name="server", allow_null_origin=bool(node.p["allow_null_origin"]),
            who_may_connect="only allowed_origins may; null and file:// with allow_null_origin")
        super().__init__(settings, node.stats, loop, count=node.count,
                         warn=lambda text: node.get_logger().warning(text))
        self.node, self.p = node, node.p
        self.channels = {i: Channel(i, t, TOPIC_TYPES[t], msg_defs.full_text(TOPIC_TYPES[t]))
                         for i, t in enumerate(self.p["topics"], start=1)}
        self.channel_of = {c.topic: c.id for c in self.channels.values()}
        self.latest: dict[str, tuple[int, bytes]] = {}   # latched topic -> (receive ns, CDR)
        self.session_id = str(time.time_ns())

    # -- ROS -> clients -------------------------------------------------------------------------
    def on_ros_message(self, topic: str, data: bytes) -> None:   # rclpy's thread
        self.hand_off(topic, (time.time_ns(), bytes(data)))

    def fan_out(self, topic: str, item: tuple[int, bytes]) -> None:
        if topics.is_latched(topic):
            self.latest[topic] = item
        channel = self.channel_of[topic]
        for client in self.clients:
            sid = client.by_channel.get(channel)
            if sid is not None:
                self.offer(client, sid, item)

    @staticmethod
    def frame(sid: int, item: tuple[int, bytes]) -> bytes:
        stamp, payload = item
        return struct.pack("<BIQ", OP_MESSAGE_DATA, sid, stamp) + payload

    def offer(self, client: Client, sid: int, item: tuple[int, bytes]) -> None:
        client.queues[sid].append(self.frame(sid, item))   # a full queue drops its oldest frame
        client.wake.set()

    def outgoing(self, client: Client) -> list[collections.deque]:
        return list(client.queues.values())

    # -- clients -> server ----------------------------------------------------------------------
    async def status(self, client: Client, message: str, level: int = STATUS_ERROR) -> None:
        await self.send_json(client, {"op": "status", "level": level, "message": message})

    async def error(self, client: Client, message: str, request_id=None) -> None:
        """A status of level error (the protocol's requests have no ids)."""
        await self.status(client, message)

    async def handle(self, client: Client, raw) -> None:
        if not await self.within_limits(client, raw):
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
        await self.dispatch(client, op, lambda: handler(client, req))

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
    async def on_connect(self, client: Client, slot) -> None:
        await self.send_json(client, {"op": "serverInfo", "name": "train-advisory", "capabilities": [],
                                      "supportedEncodings": [], "metadata": {}, "sessionId": self.session_id})
        await self.send_json(client, {"op": "advertise",
                                      "channels": [c.advertisement() for c in self.channels.values()]})

    def http_reply(self, request, host: str | None):
        return self.refuse(host, HTTPStatus.UPGRADE_REQUIRED, f"the Foxglove WebSocket endpoint of train-advisory: "
                                                              f"connect with the {SUBPROTOCOL} subprotocol")

    def check_handshake(self, request) -> HandshakeVerdict:
        offered = {p.strip() for v in request.headers.get_all("Sec-WebSocket-Protocol") for p in v.split(",")}
        if SUBPROTOCOL not in offered:
            return HandshakeVerdict.refuse(HTTPStatus.BAD_REQUEST, f"this endpoint speaks the {SUBPROTOCOL} "
                                                                   f"subprotocol only")
        return HandshakeVerdict()


def _uint32(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and 0 <= value <= MAX_SUBSCRIPTION_ID


async def _serve(node: FoxgloveNode, stop: asyncio.Event) -> None:
    server = FoxgloveServer(node, asyncio.get_running_loop())

    def listening() -> None:
        url = f"ws://{node.p['host']}:{node.p['port']}"
        node.get_logger().info(f"Foxglove WebSocket ({SUBPROTOCOL}) on {url}: {len(server.channels)} channels")
        print(f"foxglove: listening on {url}", flush=True)

    await server.serve(stop, subprotocols=[SUBPROTOCOL], on_listening=listening)


def main() -> int:
    return serve_beside_asyncio(FoxgloveNode, _serve)


if __name__ == "__main__":
    sys.exit(main())

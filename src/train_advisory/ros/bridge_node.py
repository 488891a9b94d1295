"""The rosbridge endpoint: a websocket server speaking the rosbridge v2 protocol, so unmodified
roslibpy and roslibjs clients (the driver display, dashboards) reach the stack's topics.

Why our own and not rosbridge_suite or the ``rosbridge-server-rs`` wheel: rosbridge_suite has no
wheel; the Rust server (0.1.x) is young, and the stack needs what neither gives as such — an
allow-list per topic, consumers that are read-only except for named inputs, frame-size and rate
limits with an error reply instead of a dropped connection, and the driver display served from
the same port. The protocol part is small: ``subscribe`` (``throttle_rate``, ``queue_length``),
``unsubscribe``, ``advertise``, ``unadvertise``, ``publish`` and ``call_service``
(``/rosapi/topics``, ``/rosapi/get_time``: the stack has no other service), with ``status``
replies for errors, as rosbridge sends them.

Threads: rclpy spins in its own thread; the websocket server runs on asyncio in the main thread.
A ROS message is converted to JSON once, then queued to each subscribed client (a bounded queue
per client and topic: a slow client loses its oldest messages, never blocks the others).
"""

from __future__ import annotations

import asyncio
import collections
import json
import mimetypes
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from http import HTTPStatus
from pathlib import Path

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node

from train_advisory.io import topics
from train_advisory.io.resources import dmi_dir
from train_advisory.ros.common import ParameterSpec, declare, qos_for
from train_advisory.ros.msg_json import MessageFieldError, from_json, message_class, normalise_type, to_json

TOPIC_TYPES = {t.name: t.type for t in topics.TOPICS}   # the topics the bridge knows: the contract's
DMI_DIR = dmi_dir()


def _topic_list(value):
    if not isinstance(value, list) or not all(isinstance(t, str) for t in value):
        return "must be a list of topic names"
    unknown = [t for t in value if t not in TOPIC_TYPES]
    return f"unknown topics {unknown} (known: {sorted(TOPIC_TYPES)})" if unknown else None


PARAMS = {
    "host": ParameterSpec("127.0.0.1", "address to bind (127.0.0.1: this machine only)"),
    "port": ParameterSpec(9090, "websocket and display port (rosbridge's default 9090)"),
    "readable_topics": ParameterSpec(list(topics.BRIDGE_READABLE), "topics clients may subscribe to",
                                     check=_topic_list),
    "writable_topics": ParameterSpec(list(topics.BRIDGE_WRITABLE), "topics clients may publish to (inputs)",
                                     check=_topic_list),
    "max_frame_bytes": ParameterSpec(65536, "largest request accepted; larger ones get an error reply"),
    "max_messages_per_s": ParameterSpec(50.0, "requests per second per client (burst of as many)", low=0.1),
    "max_clients": ParameterSpec(200, "connections at once; more are refused with HTTP 503"),
    "max_queue_length": ParameterSpec(100, "largest queue_length a subscription may ask for"),
    "dmi_dir": ParameterSpec("", "folder of the driver display served over HTTP (default: the package's)"),
    "roslibjs_file": ParameterSpec("", "roslib.min.js served as /roslib.min.js (default: the one setup.sh "
                                       "installs into the venv)"),
}
ROSLIBJS = Path(sys.prefix) / "share" / "train-advisory" / "node_modules" / "roslib" / "build" / "roslib.min.js"


class BridgeNode(Node):
    """The ROS side: lazily created subscriptions and publishers for the allowed topics."""

    def __init__(self):
        super().__init__("rosbridge")
        self.p = declare(self, PARAMS)
        self.readable = set(self.p["readable_topics"])
        self.writable = set(self.p["writable_topics"])
        self.subs = {}
        self.pubs = {}
        self.lock = threading.Lock()

    def ensure_subscription(self, topic: str, callback) -> None:
        with self.lock:
            if topic not in self.subs:
                self.subs[topic] = self.create_subscription(message_class(TOPIC_TYPES[topic]), topic,
                                                            lambda m, t=topic: callback(t, m), qos_for(topic))

    def publisher(self, topic: str):
        with self.lock:
            if topic not in self.pubs:
                self.pubs[topic] = self.create_publisher(message_class(TOPIC_TYPES[topic]), topic, qos_for(topic))
            return self.pubs[topic]


@dataclass
class Subscription:
    throttle_s: float
    queue: collections.deque
    last_sent: float = 0.0
    flush: asyncio.TimerHandle | None = None
    pending: str | None = None       # newest message held back by the throttle


@dataclass(eq=False)
class Client:
    ws: object
    cid: int
    tokens: float
    stamp: float
    subs: dict = field(default_factory=dict)
    wake: asyncio.Event = field(default_factory=asyncio.Event)
    last_rate_error: float = 0.0


class Bridge:
    """The websocket side: one :class:`Client` per connection, fan-out of ROS messages."""

    def __init__(self, node: BridgeNode, loop: asyncio.AbstractEventLoop):
        self.node, self.loop = node, loop
        self.p = node.p
        self.clients: set[Client] = set()
        self.latest: dict[str, str] = {}    # last JSON per latched topic, for late subscribers
        self.next_id = 0
        self.dmi_dir = Path(self.p["dmi_dir"]) if self.p["dmi_dir"] else DMI_DIR

    # -- ROS -> clients -------------------------------------------------------------------------
    def on_ros_message(self, topic: str, msg) -> None:   # rclpy's thread
        text = json.dumps({"op": "publish", "topic": topic, "msg": to_json(msg)}, allow_nan=False)
        self.loop.call_soon_threadsafe(self.fan_out, topic, text)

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
        sub.queue.append(text)   # a full queue drops its oldest message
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
        size = len(raw.encode() if isinstance(raw, str) else raw)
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
            req = json.loads(raw)
        except (ValueError, UnicodeDecodeError) as exc:
            return await self.error(client, f"not valid JSON: {exc}")
        if not isinstance(req, dict) or not isinstance(req.get("op"), str):
            return await self.error(client, "a request must be a JSON object with a string field 'op'")
        op, req_id = req["op"], req.get("id")
        handler = {"subscribe": self.op_subscribe, "unsubscribe": self.op_unsubscribe,
                   "advertise": self.op_advertise, "unadvertise": self.op_unadvertise,
                   "publish": self.op_publish, "call_service": self.op_call_service}.get(op)
        if handler is None:
            return await self.error(client, f"unknown op {op!r} (supported: subscribe, unsubscribe, advertise, "
                                            f"unadvertise, publish, call_service)", req_id)
        await handler(client, req, req_id)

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
        if isinstance(throttle, bool) or not isinstance(throttle, (int, float)) or throttle < 0:
            return await self.error(client, "throttle_rate must be a number of milliseconds >= 0", req_id)
        if isinstance(queue, bool) or not isinstance(queue, int) or queue < 0:
            return await self.error(client, "queue_length must be an integer >= 0", req_id)
        if req.get("compression") not in (None, "none"):
            return await self.error(client, f"compression {req.get('compression')!r} is not supported (none)", req_id)
        depth = min(queue or 10, int(self.p["max_queue_length"]))
        old = client.subs.get(topic)
        if old is not None and old.flush is not None:
            old.flush.cancel()
        sub = Subscription(throttle_s=float(throttle) / 1000.0, queue=collections.deque(maxlen=depth))
        client.subs[topic] = sub
        self.node.ensure_subscription(topic, self.on_ros_message)
        if topic in self.latest:
            self.offer(client, topic, sub, self.latest[topic], time.monotonic())

    async def op_unsubscribe(self, client: Client, req: dict, req_id) -> None:
        sub = client.subs.pop(req.get("topic"), None)
        if sub is None:
            return await self.error(client, f"not subscribed to {req.get('topic')!r}", req_id)
        if sub.flush is not None:
            sub.flush.cancel()

    def _writable(self, topic) -> str | None:
        if not isinstance(topic, str) or topic not in self.node.writable:
            return (f"topic {topic!r} is not writable through the bridge (consumers are read-only; writable: "
                    f"{', '.join(sorted(self.node.writable)) or 'none'})")
        return None

    async def op_advertise(self, client: Client, req: dict, req_id) -> None:
        topic = req.get("topic")
        problem = self._writable(topic) or self._check_type(topic, req)
        if problem:
            return await self.error(client, problem, req_id)
        self.node.publisher(topic)

    async def op_unadvertise(self, client: Client, req: dict, req_id) -> None:
        problem = self._writable(req.get("topic"))
        if problem:
            return await self.error(client, problem, req_id)

    async def op_publish(self, client: Client, req: dict, req_id) -> None:
        topic = req.get("topic")
        problem = self._writable(topic) or self._check_type(topic, req)
        if problem:
            return await self.error(client, problem, req_id)
        try:
            msg = from_json(message_class(TOPIC_TYPES[topic]), req.get("msg", {}))
        except MessageFieldError as exc:
            return await self.error(client, f"publish to {topic}: {exc}", req_id)
        self.node.publisher(topic).publish(msg)

    async def op_call_service(self, client: Client, req: dict, req_id) -> None:
        service = req.get("service")
        values, ok = None, True
        if service == "/rosapi/topics":
            names = sorted(self.node.readable | self.node.writable)
            values = {"topics": names, "types": [TOPIC_TYPES[t] for t in names]}
        elif service == "/rosapi/get_time":
            ns = self.node.get_clock().now().nanoseconds
            values = {"time": {"sec": ns // 10**9, "nanosec": ns % 10**9}}
        else:
            ok = False
            values = f"service {service!r} is not available (the stack offers /rosapi/topics, /rosapi/get_time)"
        obj = {"op": "service_response", "service": service, "values": values, "result": ok}
        if req_id is not None:
            obj["id"] = req_id
        await self.reply(client, obj)

    # -- connections and HTTP ---------------------------------------------------------------------
    async def serve_client(self, ws) -> None:
        rate = float(self.p["max_messages_per_s"])
        self.next_id += 1
        client = Client(ws=ws, cid=self.next_id, tokens=rate, stamp=time.monotonic())
        self.clients.add(client)
        sender = asyncio.create_task(self.sender(client))
        try:
            async for raw in ws:
                await self.handle(client, raw)
        except Exception as exc:  # noqa: BLE001 - one client's failure must not reach the others
            if type(exc).__name__ not in ("ConnectionClosedOK", "ConnectionClosedError", "ConnectionClosed"):
                self.node.get_logger().warning(f"client {client.cid}: {type(exc).__name__}: {exc}")
        finally:
            sender.cancel()
            for sub in client.subs.values():
                if sub.flush is not None:
                    sub.flush.cancel()
            self.clients.discard(client)

    def process_request(self, connection, request):
        from websockets.datastructures import Headers
        from websockets.http11 import Response

        def respond(status: HTTPStatus, body: bytes, ctype: str = "text/plain; charset=utf-8"):
            headers = Headers([("Content-Type", ctype), ("Content-Length", str(len(body))),
                               ("Cache-Control", "no-cache"), ("Connection", "close")])
            return Response(status.value, status.phrase, headers, body)

        if request.headers.get("Upgrade", "").lower() == "websocket":
            if len(self.clients) >= int(self.p["max_clients"]):
                return respond(HTTPStatus.SERVICE_UNAVAILABLE, b"too many clients\n")
            return None
        path = request.path.split("?", 1)[0]
        rel = "index.html" if path in ("/", "") else path.lstrip("/")
        target = (self.dmi_dir / rel).resolve()
        if rel == "roslib.min.js":
            target = Path(self.p["roslibjs_file"]) if self.p["roslibjs_file"] else ROSLIBJS
            if not target.is_file():
                return respond(HTTPStatus.NOT_FOUND, f"roslibjs not installed at {target}: run scripts/setup.sh\n"
                                                     .encode())
        elif self.dmi_dir.resolve() not in target.parents or not target.is_file():
            return respond(HTTPStatus.NOT_FOUND, f"not found: {path}\n".encode())
        ctype = mimetypes.guess_type(target.name)[0] or "application/octet-stream"
        return respond(HTTPStatus.OK, target.read_bytes(), ctype)


async def _serve(node: BridgeNode, stop: asyncio.Event) -> None:
    from websockets.asyncio.server import serve

    bridge = Bridge(node, asyncio.get_running_loop())
    limit = int(node.p["max_frame_bytes"])
    async with serve(bridge.serve_client, node.p["host"], int(node.p["port"]), process_request=bridge.process_request,
                     max_size=max(4 * limit, 1 << 20), ping_interval=20, ping_timeout=20):
        node.get_logger().info(f"rosbridge v2 on ws://{node.p['host']}:{node.p['port']}, driver display on "
                               f"http://{node.p['host']}:{node.p['port']}/")
        print(f"rosbridge: listening on ws://{node.p['host']}:{node.p['port']}", flush=True)
        await stop.wait()


def main() -> int:
    rclpy.init(args=sys.argv)
    node = executor = spinner = None
    try:
        node = BridgeNode()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        spinner = threading.Thread(target=_spin, args=(executor,), daemon=True)
        spinner.start()

        async def run():
            stop = asyncio.Event()
            loop = asyncio.get_running_loop()
            for sig in (signal.SIGINT, signal.SIGTERM):
                loop.add_signal_handler(sig, stop.set)
            await _serve(node, stop)

        asyncio.run(run())
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ValueError as exc:  # a bad parameter
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:    # the port is taken
        print(f"error: cannot listen: {exc}", file=sys.stderr)
        return 2
    finally:
        if executor is not None:
            executor.shutdown(timeout_sec=5.0)
        if spinner is not None:
            spinner.join(timeout=5.0)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


def _spin(executor) -> None:
    try:
        executor.spin()
    except (ExternalShutdownException, KeyboardInterrupt):
        pass

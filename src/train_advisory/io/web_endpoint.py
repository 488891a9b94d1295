"""One websocket endpoint, without ROS: what the rosbridge endpoint
(:mod:`train_advisory.ros.bridge_node`) and the Foxglove endpoint
(:mod:`train_advisory.ros.foxglove_node`) share; each adds only its protocol.

A :class:`WebEndpoint` serves one port with the ``websockets`` asyncio server (the reference Python
implementation of RFC 6455; it comes with the ``ros`` extra and is imported where it is used, so
the core imports without it).

- **The handshake** (:meth:`WebEndpoint.process_request`), in this order: the ``Host`` must name
  this endpoint (HTTP 403; a DNS-rebound name is refused: :class:`~train_advisory.io.web_policy.EndpointPolicy`);
  a request that is not a websocket upgrade is the protocol's (:meth:`WebEndpoint.http_reply`: the
  bridge serves the display's files, Foxglove answers 426); at most one ``Origin``, and that one
  accepted by the policy (403; clients without an ``Origin``, tools and native clients, are
  accepted); the protocol's own check (:meth:`WebEndpoint.check_handshake`: the bridge's
  ``?token=``, Foxglove's subprotocol); then admission: ``max_clients`` connections at once,
  ``reserved_display_slots`` more that only the endpoint's own page may use, and at most
  ``max_clients_per_origin`` from one origin (clients without an ``Origin`` count as one), HTTP 503
  beyond. A connection holds its :class:`Slot` from the handshake until it ends, so a client over
  a limit is told why in the handshake.
- **HTTP replies** carry ``Content-Length``, ``Cache-Control: no-cache``, ``Connection: close``,
  the security headers (:data:`~train_advisory.io.web_policy.SECURITY_HEADERS`) and the
  protocol's ``Content-Security-Policy``.
- **Requests**: at most ``max_frame_bytes`` a frame and ``max_messages_per_s`` per client (a token
  bucket with a burst of as many); beyond, the protocol's error reply (the rate error at most
  once a second, not one per dropped request), never a dropped connection. A request the checks
  missed that raises is counted (``request_errors``) and answered with an error; the connection
  stays, and one client's failure never reaches the others.
- **The hand-off** from the thread that produces messages (rclpy's) to asyncio:
  :meth:`WebEndpoint.hand_off` is thread-safe and bounded (``handoff_queue`` stream messages, the
  oldest dropped and counted as ``handoff_dropped`` when asyncio falls behind; the newest of each
  latched topic always) and wakes the loop once per batch, not once per message;
  :meth:`WebEndpoint.drain` gives each message to the protocol's :meth:`WebEndpoint.fan_out` in the
  loop (one that raises is counted as ``callback_errors`` and the others go on). Each client has
  a sender task writing what the protocol queued for it (bounded queues: a slow client loses its
  oldest messages, never blocks the others).
- **The counts** (:class:`EndpointStats`), which the nodes publish on ``/diagnostics``.

A protocol subclasses :class:`WebEndpoint`, sets ``client_type`` (its :class:`EndpointClient`)
and fills in the hooks: :meth:`~WebEndpoint.handle`, :meth:`~WebEndpoint.error`,
:meth:`~WebEndpoint.fan_out`, :meth:`~WebEndpoint.outgoing`, and where it needs them
:meth:`~WebEndpoint.on_connect`, :meth:`~WebEndpoint.forget`, :meth:`~WebEndpoint.http_reply`,
:meth:`~WebEndpoint.check_handshake` and :meth:`~WebEndpoint.content_security_policy`.
"""

from __future__ import annotations

import asyncio
import collections
import dataclasses
import json
import logging
import threading
import time
from collections.abc import Awaitable, Callable, Iterable
from dataclasses import dataclass, field
from http import HTTPStatus
from typing import NamedTuple

from train_advisory.io import topics
from train_advisory.io.web_policy import SECURITY_HEADERS, EndpointPolicy, is_connection_closed, one_header

PLAIN_TEXT = "text/plain; charset=utf-8"
RATE_ERROR_PERIOD_S = 1.0        # at most one rate-limit error a second per client
PING_PERIOD_S = 20.0             # websocket pings, and how long a pong may take
MIN_MAX_SIZE_BYTES = 1 << 20     # the largest frame websockets reads: 4 x max_frame_bytes, at least this

_log = logging.getLogger(__name__)


@dataclass
class EndpointStats:
    """An endpoint's counts (a protocol adds its own fields), published on /diagnostics."""

    clients: int = 0
    callback_errors: int = 0      # a producer callback or a fan-out raised: logged, the thread goes on
    ros_thread_errors: int = 0    # the producer's executor itself raised: logged, spinning resumes
    handoff_dropped: int = 0      # stream messages dropped as the asyncio side fell behind
    request_errors: int = 0       # a request that raised inside the endpoint (answered with an error)
    refused_origin: int = 0
    refused_host: int = 0
    refused_full: int = 0
    last_error: str = ""

    def values(self) -> dict[str, str]:
        """Every count by name, then ``last_error``, as text."""
        names = [f.name for f in dataclasses.fields(self) if f.name != "last_error"]
        return {**{name: str(getattr(self, name)) for name in names}, "last_error": str(self.last_error)}


@dataclass(frozen=True)
class EndpointSettings:
    """What an endpoint is bound to, who may connect and its limits (its node's parameters)."""

    host: str                     # the address bound, as given
    policy: EndpointPolicy
    max_frame_bytes: int
    max_messages_per_s: float
    max_clients: int
    max_clients_per_origin: int
    reserved_display_slots: int   # beyond max_clients, for the endpoint's own page only
    handoff_queue: int
    who_may_connect: str          # the end of an origin's refusal: which origins may
    name: str                     # how a request's failure names the endpoint ("bridge", "server")

    @classmethod
    def from_params(cls, p, *, what: str, name: str, who_may_connect: str, serves_page: bool = False,
                    allow_null_origin: bool = False) -> EndpointSettings:
        """The settings from a node's parameters ``host``, ``port``, ``allowed_hosts``,
        ``allowed_origins``, ``max_frame_bytes``, ``max_messages_per_s``, ``max_clients``,
        ``max_clients_per_origin``, ``handoff_queue`` and, when it has it, ``reserved_display_slots``."""
        policy = EndpointPolicy.bound_to(p["host"], p["port"], p["allowed_hosts"], p["allowed_origins"], what,
                                         serves_page=serves_page, allow_null_origin=allow_null_origin)
        return cls(host=p["host"], policy=policy, max_frame_bytes=int(p["max_frame_bytes"]),
                   max_messages_per_s=float(p["max_messages_per_s"]), max_clients=int(p["max_clients"]),
                   max_clients_per_origin=int(p["max_clients_per_origin"]),
                   reserved_display_slots=int(p.get("reserved_display_slots", 0)),
                   handoff_queue=int(p["handoff_queue"]), who_may_connect=who_may_connect, name=name)


@dataclass(eq=False)
class Slot:
    """An admitted connection, from its handshake on: which origin it counts against."""

    origin: str                   # "" for a client without an Origin
    display: bool                 # the endpoint's own page (the driver display)
    authenticated: bool = False   # its handshake carried the right credential (the bridge's ?token=)


class Refusal(NamedTuple):
    """An HTTP refusal of a handshake: the status and the text of the body."""

    status: HTTPStatus
    text: str


class HandshakeVerdict(NamedTuple):
    """The protocol's own check of a handshake: a refusal, or what the connection is granted."""

    refusal: Refusal | None = None
    authenticated: bool = False

    @classmethod
    def refuse(cls, status: HTTPStatus, text: str) -> HandshakeVerdict:
        return cls(refusal=Refusal(status, text))


@dataclass(eq=False)
class EndpointClient:
    """One connection: its websocket, id, token bucket and the sender's wake-up (a protocol adds
    its subscriptions)."""

    ws: object
    cid: int
    tokens: float
    stamp: float
    wake: asyncio.Event = field(default_factory=asyncio.Event)
    last_rate_error: float = 0.0


class WebEndpoint:
    """The websocket side of an endpoint, for a protocol to subclass (see the module's text)."""

    client_type: type[EndpointClient] = EndpointClient

    def __init__(self, settings: EndpointSettings, stats: EndpointStats, loop: asyncio.AbstractEventLoop | None, *,
                 count: Callable[[str, str], None] | None = None, warn: Callable[[str], None] | None = None):
        """``count(counter, text)`` counts a failure in ``stats`` and logs it (by default: counted,
        logged with :mod:`logging`); ``warn(text)`` logs a client's failure."""
        self.settings, self.policy, self.stats, self.loop = settings, settings.policy, stats, loop
        self.count = count or self._count
        self.warn = warn or _log.warning
        self.clients: set[EndpointClient] = set()
        self.slots: dict[object, Slot] = {}   # connection -> its slot, from the handshake until it ends
        self.next_id = 0
        # the hand-off from the producer's thread: stream messages in order (bounded), the newest per latched topic
        self.handoff: collections.deque = collections.deque(maxlen=settings.handoff_queue)
        self.handoff_latched: dict[str, object] = {}
        self.handoff_lock = threading.Lock()
        self.drain_scheduled = False

    def _count(self, counter: str, text: str) -> None:
        setattr(self.stats, counter, getattr(self.stats, counter) + 1)
        self.stats.last_error = text[:300]
        _log.error("%s: %s", counter.replace("_", " "), text)

    # -- the protocol's hooks -------------------------------------------------------------------
    async def handle(self, client: EndpointClient, raw: str | bytes) -> None:
        """Answer one frame from a client (after :meth:`within_limits`)."""
        raise NotImplementedError

    async def error(self, client: EndpointClient, text: str, request_id=None) -> None:
        """Answer a request with the protocol's error reply (``request_id``: the request's id, if any)."""
        raise NotImplementedError

    def fan_out(self, topic: str, item) -> None:
        """Queue a handed-off message to the clients that subscribe to ``topic`` (in the loop)."""
        raise NotImplementedError

    def outgoing(self, client: EndpointClient) -> Iterable[collections.deque]:
        """The client's queues of frames to send, one frame from each in turn."""
        raise NotImplementedError

    async def on_connect(self, client: EndpointClient, slot: Slot) -> None:
        """A connection opened (what the protocol sends first, what its slot grants)."""

    def forget(self, client: EndpointClient) -> None:
        """A connection ended: drop what the protocol holds for it."""

    def http_reply(self, request, host: str | None):
        """The reply to a plain HTTP request (not a websocket upgrade) whose Host is accepted."""
        return self.refuse(host, HTTPStatus.UPGRADE_REQUIRED, "this endpoint speaks websocket only")

    def check_handshake(self, request) -> HandshakeVerdict:
        """The protocol's check of a websocket handshake whose Host and Origin are accepted."""
        return HandshakeVerdict()

    def content_security_policy(self, host: str | None) -> str:
        """The Content-Security-Policy of a reply; ``host``: the accepted Host it was asked by, or None."""
        return "default-src 'none'; frame-ancestors 'none'"

    # -- ROS (or any producer thread) -> clients -------------------------------------------------
    def hand_off(self, topic: str, item) -> None:
        """Give a message to the loop; thread-safe, never blocks (see the module's text)."""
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
        """In the loop: everything handed off since the last drain, latched topics first, to :meth:`fan_out`."""
        with self.handoff_lock:
            latched, self.handoff_latched = self.handoff_latched, {}
            stream = list(self.handoff)
            self.handoff.clear()
            self.drain_scheduled = False
        for topic, item in [*latched.items(), *stream]:
            try:
                self.fan_out(topic, item)
            except Exception as exc:  # noqa: BLE001 - one message must not stop the others
                self.count("callback_errors", f"fan-out of {topic}: {type(exc).__name__}: {exc}")

    async def sender(self, client: EndpointClient) -> None:
        while True:
            await client.wake.wait()
            client.wake.clear()
            while True:
                batch = [q.popleft() for q in self.outgoing(client) if q]
                if not batch:
                    break
                for data in batch:
                    await client.ws.send(data)

    # -- clients -> endpoint --------------------------------------------------------------------
    async def send_json(self, client: EndpointClient, obj: dict) -> None:
        await client.ws.send(json.dumps(obj, allow_nan=False))

    def take_token(self, client: EndpointClient) -> bool:
        """One request from the client's token bucket (``max_messages_per_s``, a burst of as many)."""
        now = time.monotonic()
        rate = self.settings.max_messages_per_s
        client.tokens = min(rate, client.tokens + (now - client.stamp) * rate)
        client.stamp = now
        if client.tokens < 1.0:
            return False
        client.tokens -= 1.0
        return True

    async def within_limits(self, client: EndpointClient, raw: str | bytes) -> bool:
        """Whether a frame is within the size and rate limits; if not, answered (or dropped)."""
        size = len(raw.encode("utf-8", "surrogatepass") if isinstance(raw, str) else raw)
        if size > self.settings.max_frame_bytes:
            await self.error(client, f"frame of {size} bytes is over the limit of "
                                     f"{self.settings.max_frame_bytes} bytes")
            return False
        if not self.take_token(client):
            now = time.monotonic()
            if now - client.last_rate_error > RATE_ERROR_PERIOD_S:
                client.last_rate_error = now
                await self.error(client, f"rate limit: more than {self.settings.max_messages_per_s:g} "
                                         f"requests per second; requests dropped")
            return False
        return True

    async def dispatch(self, client: EndpointClient, op: str, call: Callable[[], Awaitable[None]],
                       request_id=None) -> None:
        """Run a request's handler; one that raises is counted and answered, the connection stays."""
        try:
            await call()
        except Exception as exc:  # noqa: BLE001 - a request the checks missed: answered, the connection stays
            if is_connection_closed(exc):
                raise
            self.count("request_errors", f"client {client.cid} op {op}: {type(exc).__name__}: {exc}")
            await self.error(client, f"{op} failed in the {self.settings.name}: {type(exc).__name__}", request_id)

    # -- connections and HTTP -------------------------------------------------------------------
    async def serve_client(self, ws) -> None:
        """One connection, from the handshake's end to its close."""
        self.next_id += 1
        slot = self.slots.get(ws) or Slot(origin="", display=False)
        client = self.client_type(ws=ws, cid=self.next_id, tokens=self.settings.max_messages_per_s,
                                  stamp=time.monotonic())
        self.clients.add(client)
        self.stats.clients = len(self.clients)
        sender = asyncio.create_task(self.sender(client))
        try:
            await self.on_connect(client, slot)
            async for raw in ws:
                await self.handle(client, raw)
        except Exception as exc:  # noqa: BLE001 - one client's failure must not reach the others
            if not is_connection_closed(exc):
                self.warn(f"client {client.cid}: {type(exc).__name__}: {exc}")
        finally:
            sender.cancel()
            self.forget(client)
            self.clients.discard(client)
            self.slots.pop(ws, None)
            self.stats.clients = len(self.clients)

    def _host_problem(self, header: str | None) -> str | None:
        """Why a Host header does not name this endpoint (DNS rebinding: a page's own name pointed here)."""
        return self.policy.host_problem(header)

    def _admit(self, origin: str, display: bool) -> str | None:
        """Why a websocket may not have a slot now (None: admitted; counted from now)."""
        from websockets.protocol import State

        for conn in [c for c in self.slots if c.state is State.CLOSED]:   # handshakes that failed later
            del self.slots[conn]
        total = len(self.slots)
        limit = self.settings.max_clients + (self.settings.reserved_display_slots if display else 0)
        if total >= limit:
            return f"too many clients ({total})"
        same = sum(1 for s in self.slots.values() if s.origin == origin)
        if same >= self.settings.max_clients_per_origin:
            return f"too many clients from {'origin ' + origin if origin else 'clients without an Origin'} ({same})"
        return None

    def respond(self, host: str | None, status: HTTPStatus, body: bytes, ctype: str = PLAIN_TEXT):
        """An HTTP reply with the headers every reply carries; ``host``: the request's Host."""
        from websockets.datastructures import Headers
        from websockets.http11 import Response

        headers = Headers([("Content-Type", ctype), ("Content-Length", str(len(body))),
                           ("Cache-Control", "no-cache"), ("Connection", "close"), *SECURITY_HEADERS])
        accepted = host if host and self._host_problem(host) is None else None
        headers["Content-Security-Policy"] = self.content_security_policy(accepted)
        return Response(status.value, status.phrase, headers, body)

    def refuse(self, host: str | None, status: HTTPStatus, text: str):
        """A plain-text reply: ``text`` and a newline."""
        return self.respond(host, status, f"{text}\n".encode())

    def process_request(self, connection, request):
        """The HTTP side of the port: the websocket handshake's checks, and the protocol's plain HTTP."""
        host = one_header(request.headers, "Host")
        problem = self._host_problem(host)
        if problem:
            self.stats.refused_host += 1
            return self.refuse(host, HTTPStatus.FORBIDDEN, f"forbidden: {problem}")
        if (one_header(request.headers, "Upgrade") or "").lower() != "websocket":
            return self.http_reply(request, host)
        origins = request.headers.get_all("Origin")
        origin, display = "", False
        if len(origins) > 1:
            self.stats.refused_origin += 1
            return self.refuse(host, HTTPStatus.FORBIDDEN, "forbidden: more than one Origin header")
        if origins:
            given = origins[0].strip()
            origin, display, accepted = self.policy.origin_verdict(given, host)
            if not accepted:
                self.stats.refused_origin += 1
                return self.refuse(host, HTTPStatus.FORBIDDEN, f"forbidden: origin {given[:80]!r} may not connect "
                                                               f"({self.settings.who_may_connect})")
        verdict = self.check_handshake(request)
        if verdict.refusal is not None:
            return self.refuse(host, verdict.refusal.status, verdict.refusal.text)
        full = self._admit(origin, display)
        if full:
            self.stats.refused_full += 1
            return self.refuse(host, HTTPStatus.SERVICE_UNAVAILABLE, full)
        self.slots[connection] = Slot(origin=origin, display=display, authenticated=verdict.authenticated)
        return None

    async def serve(self, stop: asyncio.Event, *, subprotocols: list[str] | None = None,
                    on_listening: Callable[[], None] | None = None) -> None:
        """Listen on the bound address and port until ``stop`` is set; ``on_listening()`` once listening."""
        from websockets.asyncio.server import serve

        async with serve(self.serve_client, self.settings.host, self.policy.port, process_request=self.process_request,
                         subprotocols=subprotocols, max_size=max(4 * self.settings.max_frame_bytes, MIN_MAX_SIZE_BYTES),
                         ping_interval=PING_PERIOD_S, ping_timeout=PING_PERIOD_S):
            if on_listening is not None:
                on_listening()
            await stop.wait()

"""The websocket endpoint the rosbridge and Foxglove nodes share, without ROS: a small echo
protocol on a real websocket on 127.0.0.1, reached with the ``websockets`` client.

The handshake's Host, Origin and admission checks, the HTTP replies' headers, the request limits,
a request that raises, the hand-off from another thread and the counts."""

from __future__ import annotations

import asyncio
import collections
import contextlib
import http.client
import json
import socket
import threading
from dataclasses import dataclass, field
from http import HTTPStatus

import pytest

pytest.importorskip("websockets")
from websockets.exceptions import InvalidStatus  # noqa: E402
from websockets.sync.client import connect  # noqa: E402

from train_advisory.io.web_endpoint import (  # noqa: E402
    EndpointClient,
    EndpointSettings,
    EndpointStats,
    HandshakeVerdict,
    WebEndpoint,
)
from train_advisory.io.web_policy import EndpointPolicy  # noqa: E402

OWN_TOKEN = "open-sesame"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def params(port: int, **given) -> dict:
    return {"host": "127.0.0.1", "port": port, "allowed_hosts": [], "allowed_origins": [], "max_frame_bytes": 256,
            "max_messages_per_s": 20.0, "max_clients": 4, "max_clients_per_origin": 3, "handoff_queue": 5, **given}


@dataclass(eq=False)
class EchoClient(EndpointClient):
    queue: collections.deque = field(default_factory=lambda: collections.deque(maxlen=10))
    granted: bool = False


class Echo(WebEndpoint):
    """A protocol just big enough to test the endpoint: echoes a text frame, ``boom`` raises,
    ``granted?`` says whether the handshake carried the token, handed-off items go to every client."""

    client_type = EchoClient

    async def handle(self, client, raw):
        if not await self.within_limits(client, raw):
            return
        if raw == "boom":
            return await self.dispatch(client, "boom", self.boom, "req-1")
        if raw == "granted?":
            return await self.send_json(client, {"granted": client.granted})
        await self.send_json(client, {"echo": raw})

    async def boom(self):
        raise RuntimeError("a request the checks missed")

    async def error(self, client, text, request_id=None):
        await self.send_json(client, {"error": text, "id": request_id})

    async def on_connect(self, client, slot):
        client.granted = slot.authenticated

    def fan_out(self, topic, item):
        if item == "bad":
            raise ValueError("cannot deliver")
        for client in self.clients:
            client.queue.append(json.dumps({"topic": topic, "item": item}))
            client.wake.set()

    def outgoing(self, client):
        return [client.queue]

    def check_handshake(self, request):
        if "token=wrong" in request.path:
            return HandshakeVerdict.refuse(HTTPStatus.FORBIDDEN, "forbidden: wrong token")
        return HandshakeVerdict(authenticated=f"token={OWN_TOKEN}" in request.path)

    def content_security_policy(self, host):
        return f"default-src 'none'; connect-src ws://{host}" if host else "default-src 'none'"


def make(port: int, *, serves_page=False, allow_null_origin=False, **given) -> Echo:
    settings = EndpointSettings.from_params(params(port, **given), what="echo", name="echo server",
                                            who_may_connect="only allowed_origins may",
                                            serves_page=serves_page, allow_null_origin=allow_null_origin)
    return Echo(settings, EndpointStats(), loop=None)


@contextlib.contextmanager
def serving(**kw):
    """An :class:`Echo` endpoint listening on a free port in its own thread's loop: (endpoint, ws URL)."""
    port = free_port()
    endpoint = make(port, **kw)
    listening, loop_box = threading.Event(), {}

    def run():
        async def main():
            endpoint.loop = loop_box["loop"] = asyncio.get_running_loop()
            loop_box["stop"] = stop = asyncio.Event()
            await endpoint.serve(stop, on_listening=listening.set)
        asyncio.run(main())

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    assert listening.wait(10), "the endpoint did not start"
    try:
        yield endpoint, f"ws://127.0.0.1:{port}"
    finally:
        loop_box["loop"].call_soon_threadsafe(loop_box["stop"].set)
        thread.join(timeout=10)
    assert not thread.is_alive()


def refused(url: str, **headers) -> int:
    with pytest.raises(InvalidStatus) as err:
        connect(url, additional_headers=headers, open_timeout=5)
    return err.value.response.status_code


def recv_json(ws) -> dict:
    return json.loads(ws.recv(timeout=5))


def test_a_host_that_does_not_name_the_endpoint_and_a_foreign_origin_are_refused_with_403():
    with serving(allowed_origins=["https://app.example"]) as (endpoint, url):
        port = endpoint.policy.port
        assert refused(url, Host=f"evil.example:{port}") == 403          # a DNS-rebound name
        assert refused(url, Host=f"127.0.0.1:{port + 1}") == 403         # not this port
        assert refused(url, Origin="http://evil.example") == 403
        assert refused(url, Origin="null") == 403
        with connect(url, additional_headers={"Origin": "https://app.example:443"}) as ws:   # normalised: allowed
            ws.send("hi")
            assert recv_json(ws) == {"echo": "hi"}
        with connect(url) as ws:                                       # no Origin: a tool, not a browser page
            ws.send("hi")
            assert recv_json(ws) == {"echo": "hi"}
        assert endpoint.stats.refused_host == 2 and endpoint.stats.refused_origin == 2


def test_the_protocols_handshake_check_refuses_or_grants():
    with serving() as (endpoint, url):
        assert refused(f"{url}/?token=wrong") == 403
        with connect(f"{url}/?token={OWN_TOKEN}") as ws:
            ws.send("granted?")
            assert recv_json(ws) == {"granted": True}
        with connect(url) as ws:
            ws.send("granted?")
            assert recv_json(ws) == {"granted": False}


def test_admission_limits_total_per_origin_and_the_slot_is_freed_when_a_client_leaves():
    with serving(allowed_origins=["https://a.example", "https://b.example"]) as (endpoint, url):
        a = {"Origin": "https://a.example"}
        with contextlib.ExitStack() as stack:
            for _ in range(3):
                stack.enter_context(connect(url, additional_headers=a))
            assert refused(url, **a) == 503                              # max_clients_per_origin 3
            last = stack.enter_context(connect(url, additional_headers={"Origin": "https://b.example"}))
            assert refused(url) == 503                                   # max_clients 4 in all
            last.send("still served")
            assert recv_json(last) == {"echo": "still served"}
            assert endpoint.stats.clients == 4 and endpoint.stats.refused_full == 2
        for _ in range(50):                                              # every slot given back on close
            if not endpoint.slots and endpoint.stats.clients == 0:
                break
            threading.Event().wait(0.05)
        with connect(url, additional_headers=a) as ws:
            ws.send("back")
            assert recv_json(ws) == {"echo": "back"}


def test_the_endpoints_own_page_has_reserved_slots_and_null_origins_need_allow_null_origin():
    strict = make(8800)
    lax = make(8800, allow_null_origin=True, max_clients=4, max_clients_per_origin=1)
    page = make(8800, serves_page=True, max_clients=1, reserved_display_slots=1)
    for endpoint, origin, code in ((strict, "null", 403), (strict, "file://", 403), (lax, "null", 101),
                                   (lax, "file://", 503),                  # the same origin, "null": one from it
                                   (page, "http://127.0.0.1:8800", 101),    # its own page: the Host it was reached by
                                   (page, "http://localhost:8800", 403)):   # not the Host it was reached by
        assert handshake(endpoint, Origin=origin) == code, (origin, code)
    assert handshake(page) == 503                                          # max_clients 1: taken by the page
    assert handshake(page, Origin="http://127.0.0.1:8800") == 101          # the reserved slot
    assert handshake(page, Origin="http://127.0.0.1:8800") == 503
    assert handshake(strict, Origin=["https://a.example", "https://b.example"]) == 403   # two Origin headers
    assert strict.stats.refused_origin == 3 and page.stats.refused_full == 2


class FakeConnection:
    def __init__(self):
        from websockets.protocol import State

        self.state = State.OPEN


def handshake(endpoint, **headers) -> int:
    """The status of a websocket handshake to ``endpoint`` (101: admitted), without a socket."""
    from websockets.datastructures import Headers
    from websockets.http11 import Request

    given = [("Host", "127.0.0.1:8800"), ("Upgrade", "websocket")]
    for name, value in headers.items():
        given += [(name, v) for v in (value if isinstance(value, list) else [value])]
    response = endpoint.process_request(FakeConnection(), Request("/", Headers(given)))
    return 101 if response is None else response.status_code


def test_http_replies_carry_the_security_headers_and_the_protocols_csp():
    with serving() as (endpoint, url):
        port = endpoint.policy.port
        for host, code in ((f"127.0.0.1:{port}", 426), (f"evil.example:{port}", 403)):
            conn = http.client.HTTPConnection("127.0.0.1", port, timeout=5)
            conn.request("GET", "/", headers={"Host": host})
            r = conn.getresponse()
            body = r.read()
            conn.close()
            assert r.status == code
            assert r.getheader("Content-Type") == "text/plain; charset=utf-8"
            assert int(r.getheader("Content-Length")) == len(body) and body.endswith(b"\n")
            assert r.getheader("Cache-Control") == "no-cache" and r.getheader("Connection") == "close"
            assert r.getheader("X-Content-Type-Options") == "nosniff" and r.getheader("X-Frame-Options") == "DENY"
            assert r.getheader("Referrer-Policy") == "no-referrer"
            assert r.getheader("Cross-Origin-Resource-Policy") == "same-origin"
            csp = r.getheader("Content-Security-Policy")
            assert csp == (f"default-src 'none'; connect-src ws://{host}" if code == 426 else "default-src 'none'")
        assert b"evil.example" in body and b"not a name of this echo" in body


def test_oversized_frames_too_many_requests_and_a_raising_request_are_answered_and_the_connection_stays():
    with serving() as (endpoint, url):
        with connect(url) as ws:
            ws.send("x" * 300)
            assert recv_json(ws)["error"] == "frame of 300 bytes is over the limit of 256 bytes"
            ws.send("boom")
            assert recv_json(ws) == {"error": "boom failed in the echo server: RuntimeError", "id": "req-1"}
            assert endpoint.stats.request_errors == 1 and "a request the checks missed" in endpoint.stats.last_error
            ws.send("still here")
            assert recv_json(ws) == {"echo": "still here"}
        with connect(url) as ws:                                             # a fresh bucket: a burst of 20
            for i in range(40):
                ws.send(f"m{i}")
            replies = []
            with contextlib.suppress(TimeoutError):
                while True:
                    replies.append(json.loads(ws.recv(timeout=1.0)))
            errors = [r for r in replies if "error" in r]
            assert len(errors) == 1 and errors[0]["error"] == ("rate limit: more than 20 requests per second; "
                                                               "requests dropped")   # once, not once per drop
            assert 20 <= sum("echo" in r for r in replies) < 30
            ws.send("after")                                                 # the bucket refills
            assert recv_json(ws) == {"echo": "after"}


def test_the_handoff_from_another_thread_is_bounded_and_reaches_the_clients():
    with serving(handoff_queue=5) as (endpoint, url), connect(url) as ws:
        ws.send("hello")
        assert recv_json(ws) == {"echo": "hello"}                            # connected and counted
        behind, release = threading.Event(), threading.Event()
        endpoint.loop.call_soon_threadsafe(lambda: (behind.set(), release.wait(10)))   # the loop falls behind
        assert behind.wait(5)

        def produce():
            for i in range(20):
                endpoint.hand_off("/advisory/advice", f"a{i}")
            for plan in ("p1", "p2"):
                endpoint.hand_off("/advisory/plan", plan)

        producer = threading.Thread(target=produce)
        producer.start()
        producer.join(timeout=5)
        assert len(endpoint.handoff) == 5 and endpoint.stats.handoff_dropped == 15
        assert endpoint.handoff_latched == {"/advisory/plan": "p2"}        # the newest of a latched topic
        release.set()
        got = [recv_json(ws) for _ in range(6)]
        assert got == [{"topic": "/advisory/plan", "item": "p2"},           # latched topics first, then in order
                       *({"topic": "/advisory/advice", "item": f"a{i}"} for i in range(15, 20))]
        endpoint.hand_off("/advisory/advice", "bad")                         # fan-out raises: counted, goes on
        endpoint.hand_off("/advisory/advice", "good")
        assert recv_json(ws) == {"topic": "/advisory/advice", "item": "good"}
        assert endpoint.stats.callback_errors == 1 and "cannot deliver" in endpoint.stats.last_error


def test_one_wake_up_per_batch_and_the_counts_in_order():
    class Loop:
        calls = []

        def call_soon_threadsafe(self, fn):
            self.calls.append(fn)

    endpoint = make(8800)
    endpoint.loop = loop = Loop()
    for i in range(10):
        endpoint.hand_off("/advisory/advice", i)
    assert len(loop.calls) == 1
    loop.calls[0]()
    endpoint.hand_off("/advisory/advice", 10)
    assert len(loop.calls) == 2

    @dataclass
    class MoreStats(EndpointStats):
        auth_failures: int = 0

    values = MoreStats(clients=2, auth_failures=1, last_error="x").values()
    assert list(values)[-2:] == ["auth_failures", "last_error"] and values["clients"] == "2"


def test_the_policy_of_an_endpoint_bound_to_all_interfaces():
    policy = EndpointPolicy.bound_to("0.0.0.0", 9090, ["das.example"], ["HTTP://Dash.Example:80/"], "bridge")
    assert policy.allowed_origins == {"http://dash.example"}
    for host in ("127.0.0.1:9090", "[::1]:9090", "192.168.1.20:9090", "DAS.example:9090"):
        assert policy.host_problem(host) is None, host
    assert "not this bridge's port" in policy.host_problem("192.168.1.20:9091")
    bound = EndpointPolicy.bound_to("10.0.0.5", 9090, [], [], "bridge")
    assert bound.host_problem("10.0.0.5:9090") is None and bound.host_problem("10.0.0.6:9090") is not None

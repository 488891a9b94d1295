"""What the stack's web endpoints (the rosbridge endpoint and the Foxglove endpoint) accept from a
browser or a client, without ROS: origins, Host headers, the parameters that list them, the
headers every response carries, and one endpoint's policy (:class:`EndpointPolicy`, which
:mod:`train_advisory.io.web_endpoint` applies in the handshake). ``ros/bridge_node.py`` describes
the policy.
"""

from __future__ import annotations

import ipaddress
import urllib.parse
from dataclasses import dataclass
from typing import NamedTuple

from train_advisory.io import topics

TOPIC_TYPES = {t.name: t.type for t in topics.TOPICS}   # the topics the endpoints know: the contract's
LOOPBACK_NAMES = frozenset({"127.0.0.1", "localhost", "::1"})
WILDCARD_HOSTS = frozenset({"", "0.0.0.0", "::"})
SECURITY_HEADERS = (("X-Content-Type-Options", "nosniff"), ("X-Frame-Options", "DENY"),
                    ("Referrer-Policy", "no-referrer"), ("Cross-Origin-Resource-Policy", "same-origin"))


def topic_list_problem(value):
    if not isinstance(value, list) or not all(isinstance(t, str) for t in value):
        return "must be a list of topic names"
    unknown = [t for t in value if t not in TOPIC_TYPES]
    return f"unknown topics {unknown} (known: {sorted(TOPIC_TYPES)})" if unknown else None


def normalise_origin(text: str) -> str | None:
    """``scheme://host[:port]`` in the form a browser sends it (lower case, no default port, no
    path), or None for anything else (``null``, ``file://``, a path)."""
    try:
        url = urllib.parse.urlsplit(text.strip())
        port = url.port
    except ValueError:
        return None
    if url.scheme not in ("http", "https") or not url.hostname or url.path not in ("", "/") or url.query \
            or url.fragment or url.username or url.password:
        return None
    host = f"[{url.hostname}]" if ":" in url.hostname else url.hostname
    default = {"http": 80, "https": 443}[url.scheme]
    return f"{url.scheme}://{host}" + (f":{port}" if port not in (None, default) else "")


def origin_list_problem(value):
    if not isinstance(value, list) or not all(isinstance(o, str) for o in value):
        return "must be a list of origins (http://host:port)"
    bad = [o for o in value if normalise_origin(o) is None]
    return (f"not origins {bad}: each must be http(s)://host[:port], no path ('null' and file:// pages cannot "
            f"be allowed)" if bad else None)


def host_list_problem(value):
    if not isinstance(value, list) or not all(isinstance(h, str) for h in value):
        return "must be a list of host names"
    bad = [h for h in value if not h or any(c in h for c in "/:@ ")]
    return f"not host names {bad} (a name or an IPv4 address, without a port)" if bad else None


def int_at_least(low: int):
    def check(value):
        ok = isinstance(value, int) and not isinstance(value, bool) and value >= low
        return None if ok else f"must be an integer >= {low}, got {value!r}"
    return check


def split_host(header: str) -> tuple[str, int | None] | None:
    """A Host header's (lower-case name, port or None); None when it is not host[:port]."""
    text = header.strip().lower()
    if text.startswith("["):
        end = text.find("]")
        if end < 0:
            return None
        name, rest = text[1:end], text[end + 1:]
    else:
        name, _, port_text = text.partition(":")
        rest = f":{port_text}" if _ else ""
    if rest and not (rest.startswith(":") and rest[1:].isdigit() and len(rest) <= 6):
        return None
    if not name or any(c in name for c in "/@ \\"):
        return None
    return name, int(rest[1:]) if rest else None


def is_ip(name: str) -> bool:
    try:
        ipaddress.ip_address(name)
        return True
    except ValueError:
        return False


def is_connection_closed(exc: BaseException) -> bool:
    from websockets.exceptions import ConnectionClosed
    return isinstance(exc, ConnectionClosed)


def one_header(headers, name: str) -> str | None:
    """A header's value; None when absent or given more than once."""
    values = headers.get_all(name)
    return values[0] if len(values) == 1 else None


def host_problem(header: str | None, port: int, host_names, any_interface: bool, what: str) -> str | None:
    """Why a Host header does not name the endpoint ``what`` listening on ``port`` (DNS rebinding:
    a page's own name pointed here); None when it does: one of ``host_names``, or any IP address
    when bound to all interfaces."""
    parsed = split_host(header) if header else None
    if parsed is None:
        return f"Host header {str(header)[:80]!r} is not host:port"
    name, given_port = parsed
    if (given_port if given_port is not None else 80) != port:
        return f"Host {header[:80]!r} is not this {what}'s port {port}"
    if name in host_names or (any_interface and is_ip(name)):
        return None
    return (f"Host {name[:80]!r} is not a name of this {what} (accepted: {', '.join(sorted(host_names))}"
            f"{', IP addresses' if any_interface else ''}; more with allowed_hosts)")


class OriginVerdict(NamedTuple):
    """What a browser's ``Origin`` counts as at one endpoint."""

    origin: str       # the origin it counts against in the per-origin limit
    display: bool     # the endpoint's own page (the driver display)
    accepted: bool    # it may connect


@dataclass(frozen=True)
class EndpointPolicy:
    """Who may connect to one endpoint: the Host names that name it (:func:`host_problem`) and
    the browser origins it accepts.

    ``serves_page``: the endpoint serves a page of its own (the bridge's driver display), whose
    origin (``http://`` + the Host it was reached by) is accepted and marked ``display``.
    ``allow_null_origin``: ``Origin: null`` and ``Origin: file://`` (a page loaded from a local
    file, and any sandboxed iframe) are accepted, as the origin ``"null"``. ``what`` names the
    endpoint in a refusal ("bridge", "endpoint")."""

    port: int
    host_names: frozenset[str]
    any_interface: bool
    allowed_origins: frozenset[str]
    what: str
    serves_page: bool = False
    allow_null_origin: bool = False

    @classmethod
    def bound_to(cls, host: str, port: int, allowed_hosts, allowed_origins, what: str, *, serves_page: bool = False,
                 allow_null_origin: bool = False) -> EndpointPolicy:
        """The policy of an endpoint bound to ``host`` (a wildcard: all interfaces, so any IP
        literal names it; otherwise the bound address does, besides the loopback names and
        ``allowed_hosts``)."""
        bound = str(host).strip().lower().strip("[]")
        any_interface = bound in WILDCARD_HOSTS
        names = LOOPBACK_NAMES | {h.lower() for h in allowed_hosts} | (set() if any_interface else {bound})
        return cls(port=int(port), host_names=frozenset(names), any_interface=any_interface,
                   allowed_origins=frozenset(normalise_origin(o) for o in allowed_origins), what=what,
                   serves_page=serves_page, allow_null_origin=allow_null_origin)

    def host_problem(self, header: str | None) -> str | None:
        """Why a Host header does not name this endpoint (DNS rebinding); None when it does."""
        return host_problem(header, self.port, self.host_names, self.any_interface, self.what)

    def origin_verdict(self, given: str, host: str | None) -> OriginVerdict:
        """What a browser's ``Origin`` header ``given`` (stripped) counts as, reached by ``host``:
        the origin it counts against (normalised, or its first 80 characters), whether it is
        the endpoint's own page, and whether it may connect."""
        origin = normalise_origin(given) or given[:80]
        if self.allow_null_origin and given.lower() in ("null", "file://"):
            return OriginVerdict("null", False, True)
        display = self.serves_page and origin == normalise_origin(f"http://{host}")
        return OriginVerdict(origin, display, display or origin in self.allowed_origins)

"""What the stack's web endpoints (the rosbridge endpoint and the Foxglove endpoint) accept from a
browser or a client, as plain functions without ROS: origins, Host headers, the parameters that
list them, and the headers every response carries. ``ros/bridge_node.py`` describes the policy.
"""

from __future__ import annotations

import ipaddress
import urllib.parse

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

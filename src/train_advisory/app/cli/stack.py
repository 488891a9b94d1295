"""``train-advisory stack``: the node stack from a YAML description.

``--foxglove-port PORT`` (here and in ``demo``) adds the Foxglove WebSocket endpoint
(:mod:`train_advisory.ros.foxglove_node`) to the stack as the node ``foxglove``, bound to
127.0.0.1; ``--foxglove-origin ORIGIN`` lets a browser page of that origin (the Foxglove web app:
``https://app.foxglove.dev``) connect too, ``--foxglove-allow-null-origin`` a client whose page is
a local file (``Origin: null``).
"""

from __future__ import annotations

import json
from dataclasses import replace

from train_advisory.app.supervisor import NodeSpec, Stack, StackConfig, load_stack
from train_advisory.errors import InputError

FOXGLOVE_NODE = "foxglove"
FOXGLOVE_COMMAND = ["train-advisory-foxglove", "--ros-args", "--params-file", "config/nodes.yaml"]


def add_foxglove_arguments(p) -> None:
    p.add_argument("--foxglove-port", type=int, default=None, metavar="PORT",
                   help="also serve the Foxglove WebSocket protocol (Foxglove, Lichtblick) on ws://127.0.0.1:PORT "
                        "(off by default)")
    p.add_argument("--foxglove-origin", action="append", default=[], metavar="ORIGIN",
                   help="a browser origin that may connect to the Foxglove endpoint (e.g. https://app.foxglove.dev); "
                        "repeatable")
    p.add_argument("--foxglove-allow-null-origin", action="store_true",
                   help="let clients whose page is a local file (Origin: null or file://, as a desktop build of "
                        "Foxglove or Lichtblick may send) connect to the Foxglove endpoint; a sandboxed iframe of "
                        "any web page sends null too")


def add_parser(sub) -> None:
    p = sub.add_parser("stack", help="start the node stack from a YAML description (restarts, signals)")
    p.add_argument("--config", required=True, help="stack YAML, e.g. config/stack/demo.yaml")
    add_foxglove_arguments(p)
    p.set_defaults(func=run)


def foxglove_node(port: int, origins=(), params_file: str = "config/nodes.yaml", allow_null_origin: bool = False
                  ) -> NodeSpec:
    """The Foxglove endpoint as a stack node on 127.0.0.1:``port``; InputError for a bad port or
    origin (the node would refuse them too, but only after the stack had started)."""
    from train_advisory.io.web_policy import normalise_origin

    if isinstance(port, bool) or not isinstance(port, int) or not 1 <= port <= 65535:
        raise InputError("--foxglove-port", None, f"must be a TCP port in [1, 65535], got {port!r}")
    bad = [o for o in origins if normalise_origin(o) is None]
    if bad:
        raise InputError("--foxglove-origin", None, f"not origins {bad}: each must be http(s)://host[:port], no path")
    command = [*FOXGLOVE_COMMAND[:-1], params_file, "-p", "host:=127.0.0.1", "-p", f"port:={port}"]
    if origins:
        command += ["-p", f"allowed_origins:={json.dumps(list(origins))}"]
    if allow_null_origin:
        command += ["-p", "allow_null_origin:=true"]
    return NodeSpec(FOXGLOVE_NODE, command, restart=True)


def with_foxglove(config: StackConfig, port: int | None, origins=(), params_file: str = "config/nodes.yaml",
                  allow_null_origin: bool = False) -> StackConfig:
    """``config`` with the Foxglove endpoint added (unchanged when ``port`` is None)."""
    if port is None:
        if origins or allow_null_origin:
            raise InputError("--foxglove-origin" if origins else "--foxglove-allow-null-origin", None,
                             "needs --foxglove-port")
        return config
    if any(n.name == FOXGLOVE_NODE for n in config.nodes):
        raise InputError(config.source or "stack", "nodes", f"already has a node named {FOXGLOVE_NODE!r}: drop "
                                                            f"--foxglove-port or rename it")
    return replace(config, nodes=[*config.nodes, foxglove_node(port, origins, params_file, allow_null_origin)])


def run(args) -> int:
    config = with_foxglove(load_stack(args.config), getattr(args, "foxglove_port", None),
                           getattr(args, "foxglove_origin", []),
                           allow_null_origin=getattr(args, "foxglove_allow_null_origin", False))
    return Stack(config).run()

"""Start the node stack as separate processes from one YAML description (no ``ros2 launch``).

    nodes:
      - name: replanner
        command: [train-advisory-replanner, --ros-args, --params-file, config/nodes.yaml]
        restart: true          # restarted with exponential back-off when it dies
      - name: simulated_train
        command: [train-advisory-simulated-train, --ros-args, --params-file, config/nodes.yaml]
        exit_stack: true       # when it exits, the stack shuts down with its exit code
    env: {ROS_DOMAIN_ID: "42"}  # added to the environment of every node

Executables without a path are looked up next to this Python (the project's venv) first. SIGINT
and SIGTERM are forwarded to every node; on shutdown each gets SIGINT, then SIGKILL after
``grace_s``. ``ROS_AUTOMATIC_DISCOVERY_RANGE`` defaults to LOCALHOST.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from train_advisory.io.checker import read_input

BACKOFF_START_S = 0.5
BACKOFF_MAX_S = 8.0
HEALTHY_AFTER_S = 30.0  # a node that ran this long gets its back-off reset


@dataclass
class NodeSpec:
    name: str
    command: list[str]
    restart: bool = True
    exit_stack: bool = False


@dataclass
class _Running:
    spec: NodeSpec
    proc: subprocess.Popen | None = None
    started: float = 0.0
    restarts: int = 0
    next_start: float = 0.0
    backoff: float = BACKOFF_START_S


@dataclass
class StackConfig:
    nodes: list[NodeSpec]
    env: dict[str, str] = field(default_factory=dict)
    grace_s: float = 5.0
    source: str = ""


STACK_KEYS = {"nodes", "env", "grace_s"}
NODE_KEYS = {"name", "command", "restart", "exit_stack"}


def load_stack(path: str | Path) -> StackConfig:
    """Read a stack file (``config/stack/*.yaml``, ``docker/stack.yaml``; format: this module's
    docstring and ``config/README.md``); unknown keys are errors."""
    data, check = read_input(Path(path), "yaml")
    top = check.section(data, "", STACK_KEYS)
    nodes, names = [], set()
    for n in top.sections("nodes", NODE_KEYS, nonempty=True, what="nodes"):
        name = n.string("name")
        if name in names:
            check.fail(n.key("name"), f"duplicate node name {name!r}")
        names.add(name)
        nodes.append(NodeSpec(name, n.strings("command", nonempty=True), n.boolean("restart", True),
                              n.boolean("exit_stack", False)))
    env = top.string_map("env", {})
    return StackConfig(nodes, dict(env), top.number("grace_s", 5.0, minimum=0.0), str(path))


def _resolve(command: list[str]) -> list[str]:
    from train_advisory.io.resources import bundled_path
    # relative file arguments that do not exist here are taken from the project (config/...)
    command = [c if os.path.isabs(c) or os.path.exists(c) or bundled_path(c) is None
               else str(bundled_path(c)) for c in command]
    exe = command[0]
    if os.sep not in exe:
        local = Path(sys.executable).with_name(exe)
        if local.exists():
            return [str(local), *command[1:]]
        found = shutil.which(exe)
        if found:
            return [found, *command[1:]]
    return command


class Stack:
    def __init__(self, config: StackConfig, log=None):
        self.config = config
        self.log = log or (lambda msg: print(f"[stack] {msg}", flush=True))
        self.env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", **config.env}
        self.running = [_Running(spec) for spec in config.nodes]
        self.stopping = False
        self.exit_code = 0

    def _start(self, r: _Running):
        r.proc = subprocess.Popen(_resolve(r.spec.command), env=self.env)
        r.started = time.monotonic()
        self.log(f"started {r.spec.name} (pid {r.proc.pid})")

    def _signal(self, signum, _frame):
        self.log(f"signal {signal.Signals(signum).name}: shutting down")
        self.stopping = True

    def run(self, poll_s: float = 0.1) -> int:
        previous = {s: signal.signal(s, self._signal) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            for r in self.running:
                self._start(r)
            while not self.stopping:
                now = time.monotonic()
                for r in self.running:
                    if r.proc is None:
                        if now >= r.next_start:
                            r.restarts += 1
                            self.log(f"restarting {r.spec.name} (restart {r.restarts})")
                            self._start(r)
                        continue
                    code = r.proc.poll()
                    if code is None:
                        continue
                    self.log(f"{r.spec.name} exited with code {code}")
                    if r.spec.exit_stack:
                        self.exit_code = code
                        self.stopping = True
                        break
                    r.proc = None
                    if r.spec.restart:
                        r.backoff = BACKOFF_START_S if now - r.started > HEALTHY_AFTER_S else r.backoff
                        r.next_start = now + r.backoff
                        self.log(f"{r.spec.name} will restart in {r.backoff:.1f} s")
                        r.backoff = min(2 * r.backoff, BACKOFF_MAX_S)
                time.sleep(poll_s)
        finally:
            self.shutdown()
            for s, handler in previous.items():
                signal.signal(s, handler)
        return self.exit_code

    def shutdown(self):
        alive = [r for r in self.running if r.proc is not None and r.proc.poll() is None]
        for r in alive:
            r.proc.send_signal(signal.SIGINT)
        deadline = time.monotonic() + self.config.grace_s
        for r in alive:
            try:
                r.proc.wait(timeout=max(deadline - time.monotonic(), 0.1))
            except subprocess.TimeoutExpired:
                self.log(f"{r.spec.name} did not stop: killing it")
                r.proc.kill()
                r.proc.wait()
        self.log("stopped")

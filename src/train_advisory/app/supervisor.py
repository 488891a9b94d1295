"""Start the node stack as separate processes from one YAML description (no ``ros2 launch``).

    nodes:
      - name: replanner
        command: [train-advisory-replanner, --ros-args, --params-file, config/nodes.yaml]
        restart: true          # restarted with exponential back-off when it dies
        essential: true        # if it is given up (or exits without restart), the stack stops, status 1
      - name: simulated_train
        command: [train-advisory-simulated-train, --ros-args, --params-file, config/nodes.yaml]
        exit_stack: true       # when it exits, the stack shuts down with its exit code
    env: {ROS_DOMAIN_ID: "42"}  # added to the environment of every node
    grace_s: 5                 # SIGINT, then SIGKILL after this long (default 5)
    max_restarts: 5            # a node that exits more than this often within restart_window_s
    restart_window_s: 60       # is given up (defaults 5 and 60)

Executables without a path are looked up next to this Python (the project's venv) first, then on
``PATH``; one that is found nowhere is an InputError before anything starts (exit 2).
Environment: every node gets the supervisor's own environment (``ROS_DOMAIN_ID`` and
``ROS_AUTOMATIC_DISCOVERY_RANGE`` included, as they are), with ``ROS_AUTOMATIC_DISCOVERY_RANGE``
set to LOCALHOST only where it is unset or empty, and the stack file's ``env`` on top
(:func:`node_environment`).

Nothing outlives the supervisor:

- every node runs in a process group (a session) of its own, and gets SIGTERM from the kernel
  when the supervisor dies (``prctl(PR_SET_PDEATHSIG)``, Linux);
- a reaper process (:mod:`train_advisory.app.reaper`) watches a pipe from the supervisor: when it
  ends — however the supervisor died, SIGKILL included — it stops every node's whole group
  (SIGTERM, then SIGKILL after ``grace_s``), grandchildren included;
- SIGINT, SIGTERM and SIGHUP stop the stack: each node's group gets SIGINT, then SIGKILL after
  ``grace_s``; what is left of a group whose node has exited (a grandchild) is killed too.

Restarts: a node that exits is restarted after 0.5 s, doubling up to 8 s (reset once it has run
30 s); one that exits more than ``max_restarts`` times within ``restart_window_s`` is given up,
reported on stderr, and the stack goes on without it — unless it is ``essential``, when the stack
stops with status 1 (the report names the node's own exit code). The stack also ends when no node
is left to run (status 1 if any node failed). A node that exits within ``STARTUP_S`` of its start
failed at start: the report names its last line on stderr (a busy port: ``... address already in
use``), once. Nodes' stderr passes through the supervisor (that is how it knows that line), line
by line and unchanged; their stdout does not.
"""

from __future__ import annotations

import collections
import contextlib
import ctypes
import os
import selectors
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from train_advisory.app import reaper
from train_advisory.errors import InputError
from train_advisory.io.checker import read_input

BACKOFF_START_S = 0.5
BACKOFF_MAX_S = 8.0
HEALTHY_AFTER_S = 30.0  # a node that ran this long gets its back-off reset
STARTUP_S = 5.0         # a node that exits sooner than this after its start failed at start
MAX_RESTARTS = 5
RESTART_WINDOW_S = 60.0
LAST_LINE_CHARS = 300   # of a node's last stderr line in a report
PDEATHSIG = signal.SIGTERM   # what a node gets from the kernel when the supervisor dies
EXIT_NODE_LOST = 1      # the stack's status when an essential node is lost (2 stays "bad stack file")


@dataclass
class NodeSpec:
    name: str
    command: list[str]
    restart: bool = True
    exit_stack: bool = False
    essential: bool = False


@dataclass
class StackConfig:
    nodes: list[NodeSpec]
    env: dict[str, str] = field(default_factory=dict)
    grace_s: float = 5.0
    source: str = ""
    max_restarts: int = MAX_RESTARTS
    restart_window_s: float = RESTART_WINDOW_S


STACK_KEYS = {"nodes", "env", "grace_s", "max_restarts", "restart_window_s"}
NODE_KEYS = {"name", "command", "restart", "exit_stack", "essential"}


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
                              n.boolean("exit_stack", False), n.boolean("essential", False)))
    env = top.string_map("env", {})
    return StackConfig(nodes, dict(env), top.number("grace_s", 5.0, minimum=0.0, maximum=600.0), str(path),
                       max_restarts=top.integer("max_restarts", MAX_RESTARTS, minimum=0, maximum=1000),
                       restart_window_s=top.number("restart_window_s", RESTART_WINDOW_S, minimum=0.0,
                                                   exclusive=True, maximum=86_400.0))


def node_environment(stack_env: dict[str, str], environ=None) -> dict[str, str]:
    """The environment of every node: ``environ`` (default: this process's own), with
    ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` only where it is unset or empty, then ``stack_env``
    (the stack file's ``env``) on top. ``ROS_DOMAIN_ID`` and a range set here pass unchanged."""
    env = dict(os.environ if environ is None else environ)
    if not env.get("ROS_AUTOMATIC_DISCOVERY_RANGE"):
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.update(stack_env)
    return env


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


def _executable(path: str) -> bool:
    return os.sep in path and os.path.isfile(path) and os.access(path, os.X_OK)


def _libc_prctl():
    if not sys.platform.startswith("linux"):
        return None
    try:
        return ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None


_PRCTL = _libc_prctl()
PR_SET_PDEATHSIG = 1


def _child_setup(parent_pid: int):
    """Run in the child between fork and exec (the supervisor's main loop has no other threads):
    the parent-death signal, and a check that the parent did not die before it was set."""
    def setup():
        if _PRCTL is not None:
            _PRCTL(PR_SET_PDEATHSIG, int(PDEATHSIG))
        if os.getppid() != parent_pid:
            os.kill(os.getpid(), signal.SIGKILL)
    return setup


def _status(code: int | None) -> int:
    """An exit status from a Popen return code (killed by signal N: 128 + N)."""
    if code is None:
        return 1
    return 128 - code if code < 0 else code


@dataclass
class _Running:
    spec: NodeSpec
    index: int
    command: list[str] = field(default_factory=list)
    proc: subprocess.Popen | None = None
    started: float = 0.0
    restarts: int = 0
    next_start: float = 0.0
    backoff: float = BACKOFF_START_S
    exits: collections.deque = field(default_factory=collections.deque)   # monotonic times of recent exits
    finished: bool = False      # exited for good: no restart, or given up
    given_up: bool = False
    last_code: int | None = None
    buffer: bytes = b""         # stderr not yet forwarded (a partial line)
    last_line: str = ""         # the last non-empty stderr line
    reported_line: str = ""     # the last one a report has shown
    groups: set = field(default_factory=set)   # process groups started and not yet known empty


class Stack:
    def __init__(self, config: StackConfig, log=None, warn=None):
        self.config = config
        self.log = log or (lambda msg: print(f"[stack] {msg}", flush=True))
        self.warn = warn or (lambda msg: print(f"[stack] {msg}", file=sys.stderr, flush=True))
        self.env = node_environment(config.env)
        if sys.stderr.isatty():   # the nodes' stderr is a pipe to us now: keep ROS's colours on a terminal
            self.env.setdefault("RCUTILS_COLORIZED_OUTPUT", "1")
        self.running = [_Running(spec, i) for i, spec in enumerate(config.nodes)]
        self.stopping = False
        self.exit_code = 0
        self.reaper: subprocess.Popen | None = None
        self.selector: selectors.BaseSelector | None = None

    def node_pids(self) -> dict[str, int]:
        """The process id of each node running now, by name (safe to call from another thread)."""
        return {r.spec.name: proc.pid for r in list(self.running)
                if (proc := r.proc) is not None and proc.returncode is None}

    # -- starting -------------------------------------------------------------------------------
    def check_executables(self) -> None:
        """Every node's executable exists (InputError naming the stack file and the node)."""
        for r in self.running:
            r.command = _resolve(r.spec.command)
            if not _executable(r.command[0]):
                exe = r.spec.command[0]
                where = "not found next to " + str(Path(sys.executable).parent) + " nor on PATH" \
                    if os.sep not in exe else "not an executable file"
                raise InputError(self.config.source or "stack", f"nodes[{r.index}].command[0]",
                                 f"node {r.spec.name!r}: no executable {exe!r} ({where})")

    def _start_reaper(self):
        self.reaper = subprocess.Popen([sys.executable, "-I", "-S", reaper.__file__, str(self.config.grace_s)],
                                       stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, start_new_session=True)

    def _tell_reaper(self, line: str):
        if self.reaper is None or self.reaper.stdin is None:
            return
        try:
            self.reaper.stdin.write(f"{line}\n".encode())
            self.reaper.stdin.flush()
        except OSError:   # the reaper is gone; the nodes still have their parent-death signal
            self.reaper = None

    def _start(self, r: _Running, now: float):
        r.started = now
        try:
            r.proc = subprocess.Popen(r.command, env=self.env, stdin=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                      start_new_session=True, preexec_fn=_child_setup(os.getpid()))
        except OSError as exc:   # e.g. removed or made non-executable since the stack started
            r.proc = None
            r.last_line = f"cannot start {r.command[0]}: {exc.strerror or exc}"
            self._exited(r, 127, now)
            return
        r.groups.add(r.proc.pid)
        self._tell_reaper(f"+{r.proc.pid}")
        os.set_blocking(r.proc.stderr.fileno(), False)
        self.selector.register(r.proc.stderr, selectors.EVENT_READ, r)
        self.log(f"started {r.spec.name} (pid {r.proc.pid})")

    # -- the nodes' stderr ----------------------------------------------------------------------
    def _pump(self, timeout: float):
        """Forward what the nodes wrote to stderr (waiting up to ``timeout`` for it)."""
        if not self.selector.get_map():
            time.sleep(timeout)
            return
        for key, _ in self.selector.select(timeout):
            self._read(key.data)

    def _read(self, r: _Running, final: bool = False):
        if r.proc is None or r.proc.stderr is None or r.proc.stderr.closed:
            return
        try:
            while True:
                chunk = os.read(r.proc.stderr.fileno(), 65536)
                if not chunk:
                    final = True
                    break
                self._forward(r, chunk)
                if len(chunk) < 65536:
                    break
        except (BlockingIOError, InterruptedError):
            pass
        except OSError:
            final = True
        if final:   # EOF (or closing): the rest of a partial line, and no more waiting on this pipe
            self._forward(r, b"", flush=True)
            with contextlib.suppress(KeyError, ValueError, AttributeError):
                self.selector.unregister(r.proc.stderr)

    def _forward(self, r: _Running, chunk: bytes, flush: bool = False):
        """Complete lines (and, with ``flush``, the partial rest) to our stderr, as they are."""
        lines = (r.buffer + chunk).split(b"\n")
        r.buffer = lines.pop()
        if r.buffer and (flush or len(r.buffer) > 65536):
            lines.append(r.buffer)
            r.buffer = b""
        if not lines:
            return
        data = b"".join(line + b"\n" for line in lines)
        with contextlib.suppress(OSError, ValueError):
            out = getattr(sys.stderr, "buffer", None)
            if out is not None:
                sys.stderr.flush()
                out.write(data)
                out.flush()
            else:
                sys.stderr.write(data.decode(errors="replace"))
                sys.stderr.flush()
        for line in reversed(lines):
            text = " ".join(line.decode(errors="replace").split())
            if text:
                r.last_line = text[:LAST_LINE_CHARS]
                break

    def _close_stderr(self, r: _Running):
        if r.proc is None or r.proc.stderr is None:
            return
        self._read(r, final=True)
        with contextlib.suppress(OSError):
            r.proc.stderr.close()

    # -- exits ----------------------------------------------------------------------------------
    def _kill_leftovers(self, r: _Running):
        """What is left of the node's group once it has exited (a grandchild): SIGKILL."""
        for pgid in list(r.groups):
            if reaper.group_members(pgid):
                with contextlib.suppress(OSError):
                    os.killpg(pgid, signal.SIGKILL)
            r.groups.discard(pgid)
            self._tell_reaper(f"-{pgid}")

    def _exited(self, r: _Running, code: int, now: float):
        name, ran = r.spec.name, now - r.started
        r.last_code = code
        at_start = ran < STARTUP_S
        message = (f"{name} failed at start: exited with code {code} after {ran:.1f} s" if at_start
                   else f"{name} exited with code {code}")
        if (at_start or code != 0) and r.last_line and r.last_line != r.reported_line:
            message += f": {r.last_line}"
            r.reported_line = r.last_line
        (self.warn if code != 0 or at_start else self.log)(message)
        r.proc = None
        if r.spec.exit_stack:
            self.exit_code = _status(code)
            self.stopping = True
            return
        if not r.spec.restart:
            r.finished = True
            if r.spec.essential:
                self._lost(r, code, "it is not restarted")
            return
        r.exits.append(now)
        while r.exits and r.exits[0] < now - self.config.restart_window_s:
            r.exits.popleft()
        if len(r.exits) > self.config.max_restarts:
            r.finished = r.given_up = True
            last = f"; its last line: {r.last_line}" if r.last_line else ""
            self.warn(f"giving up on {name}: it exited {len(r.exits)} times within "
                      f"{self.config.restart_window_s:g} s (max_restarts {self.config.max_restarts}){last}")
            if r.spec.essential:
                self._lost(r, code, "it was given up")
            return
        r.backoff = BACKOFF_START_S if ran > HEALTHY_AFTER_S else r.backoff
        r.next_start = now + r.backoff
        self.log(f"{name} will restart in {r.backoff:.1f} s")
        r.backoff = min(2 * r.backoff, BACKOFF_MAX_S)

    def _lost(self, r: _Running, code: int, why: str):
        self.exit_code = EXIT_NODE_LOST
        self.warn(f"{r.spec.name} is essential and {why}: stopping the stack (exit status {self.exit_code})")
        self.stopping = True

    def _tick(self, r: _Running, now: float):
        if r.finished:
            return
        if r.proc is None:
            if now >= r.next_start:
                r.restarts += 1
                self.log(f"restarting {r.spec.name} (restart {r.restarts})")
                self._start(r, now)
            return
        code = r.proc.poll()
        if code is None:
            return
        self._close_stderr(r)
        self._kill_leftovers(r)
        self._exited(r, code, now)

    # -- the loop -------------------------------------------------------------------------------
    def _signal(self, signum, _frame):
        self.log(f"signal {signal.Signals(signum).name}: shutting down")
        self.stopping = True

    def run(self, poll_s: float = 0.1) -> int:
        self.check_executables()
        signals = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
        previous = {s: signal.signal(s, self._signal) for s in signals}
        self.selector = selectors.DefaultSelector()
        try:
            self._start_reaper()
            for r in self.running:
                if not self.stopping:
                    self._start(r, time.monotonic())
            while not self.stopping:
                self._pump(poll_s)
                now = time.monotonic()
                for r in self.running:
                    self._tick(r, now)
                    if self.stopping:
                        break
                if not self.stopping and all(r.finished for r in self.running):
                    failed = any(r.given_up or r.last_code != 0 for r in self.running)
                    self.exit_code = 1 if failed else 0
                    self.log("no node left to run")
                    self.stopping = True
        finally:
            self.shutdown()
            for s, handler in previous.items():
                signal.signal(s, handler)
        return self.exit_code

    def shutdown(self):
        """SIGINT to every node's group; SIGKILL to what is left of them after ``grace_s``."""
        alive = [r for r in self.running if r.proc is not None and r.proc.poll() is None]
        for r in alive:
            with contextlib.suppress(OSError):
                os.killpg(r.proc.pid, signal.SIGINT)
        groups = {pgid for r in self.running for pgid in r.groups}
        deadline = time.monotonic() + self.config.grace_s
        while time.monotonic() < deadline:
            if self.selector is not None:
                self._pump(0.05)
            else:
                time.sleep(0.05)
            if all(r.proc.poll() is not None for r in alive) and not any(reaper.group_members(g) for g in groups):
                break
        for r in alive:
            if r.proc.poll() is None:
                self.log(f"{r.spec.name} did not stop: killing it")
        for pgid in groups:   # the nodes that did not stop, and whatever their groups still hold
            with contextlib.suppress(OSError):
                os.killpg(pgid, signal.SIGKILL)
            self._tell_reaper(f"-{pgid}")
        for r in self.running:
            if r.proc is not None:
                with contextlib.suppress(subprocess.TimeoutExpired):
                    r.proc.wait(timeout=5)
                self._close_stderr(r)
            r.groups.clear()
        if self.reaper is not None:
            with contextlib.suppress(OSError):
                self.reaper.stdin.close()   # no group left listed: the reaper just exits
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.reaper.wait(timeout=5)
        if self.selector is not None:
            self.selector.close()
        self.log("stopped")

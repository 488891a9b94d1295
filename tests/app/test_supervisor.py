"""The supervisor behind ``train-advisory stack`` with small real processes (no ROS): nothing it
started survives it, however it ends; a crash-looping node is given up; bad stack files are one
line and exit 2."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
import yaml

from train_advisory.app.reaper import group_members

CLI = str(Path(sys.executable).with_name("train-advisory"))

# a node: starts a grandchild, writes "<own pid> <grandchild pid>" to a file, then sleeps; with
# "stubborn" both ignore SIGINT and SIGTERM (only SIGKILL stops them)
NODE = textwrap.dedent("""
    import os, signal, subprocess, sys, time
    pids_file, mode = sys.argv[1], sys.argv[2]
    stubborn = "stubborn" in mode
    ignore = ("import signal; signal.signal(signal.SIGINT, signal.SIG_IGN); "
              "signal.signal(signal.SIGTERM, signal.SIG_IGN)")
    if stubborn:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
    code = (ignore if stubborn else "pass") + "; import time; time.sleep(600)"
    child = subprocess.Popen([sys.executable, "-c", code])
    with open(pids_file, "a") as fh:
        fh.write(f"{os.getpid()} {child.pid}\\n")
    if "crash" in mode:
        print("OSError: [Errno 98] error while attempting to bind on address ('127.0.0.1', 9090): "
              "address already in use", file=sys.stderr, flush=True)
        sys.exit(1)
    time.sleep(600)
""")


def alive(pid: int) -> bool:
    """Running (a zombie waiting for its parent to reap it is not)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_bytes()
    except OSError:
        return False
    return stat[stat.rfind(b")") + 2:].split()[0] not in (b"Z", b"X")


def wait_for(predicate, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.05)
    return predicate()


class StackRun:
    """``train-advisory stack`` on a stack file of NODE processes, in a session of its own."""

    def __init__(self, tmp: Path, nodes: list[dict], **top):
        self.tmp = tmp
        self.pids_file = tmp / "pids.txt"
        script = tmp / "node.py"
        script.write_text(NODE)
        spec = {"grace_s": 1.0, **top, "nodes": [
            {"name": n["name"], "command": [sys.executable, str(script), str(self.pids_file), n.get("mode", "")],
             **{k: v for k, v in n.items() if k not in ("name", "mode")}} for n in nodes]}
        self.config = tmp / "stack.yaml"
        self.config.write_text(yaml.safe_dump(spec))
        self.proc = subprocess.Popen([CLI, "stack", "--config", str(self.config)], stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True, start_new_session=True)

    def pids(self) -> list[int]:
        if not self.pids_file.exists():
            return []
        return [int(p) for line in self.pids_file.read_text().splitlines() for p in line.split()]

    def wait_started(self, processes: int, timeout_s: float = 60.0):
        assert wait_for(lambda: len(self.pids()) >= processes, timeout_s), self.finish()

    def finish(self, timeout_s: float = 60.0) -> tuple[int | None, str, str]:
        try:
            out, err = self.proc.communicate(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            os.killpg(self.proc.pid, signal.SIGKILL)
            out, err = self.proc.communicate()
            return None, out, err
        return self.proc.returncode, out, err

    def cleanup(self):
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.communicate()
        for pid in self.pids():
            if alive(pid):
                os.kill(pid, signal.SIGKILL)


@pytest.fixture
def stack_run(tmp_path):
    runs = []

    def make(nodes, **top):
        runs.append(StackRun(tmp_path, nodes, **top))
        return runs[-1]

    yield make
    for run in runs:
        run.cleanup()


def test_nothing_survives_a_sigkilled_supervisor(stack_run):
    """The nodes and their children, stubborn ones (SIGINT and SIGTERM ignored) included."""
    run = stack_run([{"name": "plain"}, {"name": "stubborn", "mode": "stubborn"}])
    run.wait_started(4)
    pids = run.pids()
    assert all(alive(p) for p in pids)
    run.proc.send_signal(signal.SIGKILL)   # the supervisor only: not its process group
    run.proc.communicate(timeout=10)
    # the parent-death signal (SIGTERM) and the reaper (SIGTERM, SIGKILL after grace_s = 1 s)
    assert wait_for(lambda: not any(alive(p) for p in pids), 10.0), [p for p in pids if alive(p)]
    assert not any(group_members(p) for p in pids[::2]), "a node's process group is not empty"


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT, signal.SIGHUP])
def test_a_signal_to_the_supervisor_stops_the_whole_tree(stack_run, signum):
    run = stack_run([{"name": "plain"}, {"name": "stubborn", "mode": "stubborn"}])
    run.wait_started(4)
    pids = run.pids()
    t0 = time.monotonic()
    run.proc.send_signal(signum)
    code, out, err = run.finish(30)
    assert code == 0, out + err
    assert time.monotonic() - t0 < 10.0
    assert "stubborn did not stop: killing it" in out
    assert wait_for(lambda: not any(alive(p) for p in pids), 5.0), [p for p in pids if alive(p)]
    assert "stopped" in out.splitlines()[-1]


def test_a_crash_looping_essential_node_is_given_up_and_ends_the_stack(stack_run):
    run = stack_run([{"name": "bridge", "mode": "crash", "essential": True}, {"name": "other"}],
                    max_restarts=2, restart_window_s=30)
    code, out, err = run.finish(60)
    assert code == 1, out + err
    starts = [line for line in out.splitlines() if "started bridge" in line]
    assert len(starts) == 3                       # the first start and max_restarts restarts
    reports = [line for line in err.splitlines() if line.startswith("[stack]")]
    assert any("giving up on bridge: it exited 3 times within 30 s" in line for line in reports), err
    assert any("bridge is essential" in line and "exit status 1" in line for line in reports), err
    # the failure at start names the node's last line, once (not at every restart)
    failed = [line for line in reports if "bridge failed at start" in line]
    assert len(failed) == 3 and sum("address already in use" in line for line in failed) == 1, reports
    # nothing left: the crashed nodes' grandchildren (killed when each node exited) nor the other node
    assert wait_for(lambda: not any(alive(p) for p in run.pids()), 5.0)


def test_a_non_essential_node_given_up_leaves_the_stack_running(stack_run):
    run = stack_run([{"name": "flaky", "mode": "crash"}, {"name": "steady"}], max_restarts=1, restart_window_s=30)
    assert wait_for(lambda: len(run.pids()) >= 6, 30)   # steady + 2 starts of flaky, 2 processes each
    time.sleep(2.0)
    assert run.proc.poll() is None
    steady = [p for p in run.pids() if alive(p)]
    assert len(steady) == 2   # the steady node and its child; flaky's grandchildren were killed
    run.proc.send_signal(signal.SIGTERM)
    code, out, err = run.finish(30)
    assert code == 0, out + err
    assert "giving up on flaky" in err and "stopping the stack" not in err


def test_a_stack_whose_nodes_all_ended_exits_non_zero(stack_run):
    run = stack_run([{"name": "flaky", "mode": "crash"}], max_restarts=0)
    code, out, err = run.finish(30)
    assert code == 1 and "giving up on flaky" in err and "no node left to run" in out


@pytest.mark.parametrize("text, field, fragment", [
    ("nodes:\n  - {name: ok, command: [sleep, '5']}\n  - {name: gone, command: [no-such-node-xyz, --x]}\n",
     "nodes[1].command[0]", "node 'gone': no executable 'no-such-node-xyz' (not found next to"),
    ("nodes:\n  - {name: a, command: [/nonexistent/node]}\n", "nodes[0].command[0]", "not an executable file"),
    ("grace_s: soon\nnodes:\n  - {name: a, command: [sleep, '5']}\n", "grace_s", "must be a number, got str 'soon'"),
    ("max_restarts: many\nnodes:\n  - {name: a, command: [sleep, '5']}\n", "max_restarts", "must be an integer"),
    ("restart_window_s: 0\nnodes:\n  - {name: a, command: [sleep, '5']}\n", "restart_window_s", "must be > 0"),
    ("nodes:\n  - {name: a, command: [sleep, '5'], essential: yes please}\n", "nodes[0].essential",
     "must be true or false"),
])
def test_a_bad_stack_file_is_one_line_and_exit_2_before_any_node_starts(tmp_path, text, field, fragment):
    path = tmp_path / "stack.yaml"
    path.write_text(text)
    proc = subprocess.run([CLI, "stack", "--config", str(path)], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    lines = proc.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"train-advisory: error: {path}: {field}: "), proc.stderr
    assert fragment in proc.stderr and "Traceback" not in proc.stderr
    assert "started" not in proc.stdout


def test_the_reaper_stops_its_groups_when_its_pipe_ends(tmp_path):
    """The reaper alone: a group it was told about is stopped (SIGTERM, then SIGKILL) at EOF."""
    from train_advisory.app import reaper
    child = subprocess.Popen([sys.executable, "-c", "import signal, time; signal.signal(signal.SIGTERM, "
                              "signal.SIG_IGN); time.sleep(600)"], start_new_session=True)
    gone = subprocess.Popen([sys.executable, "-c", "pass"], start_new_session=True)
    gone.wait()
    proc = subprocess.Popen([sys.executable, "-I", "-S", reaper.__file__, "0.5"], stdin=subprocess.PIPE,
                            start_new_session=True)
    proc.stdin.write(f"+{child.pid}\n+{gone.pid}\n-{gone.pid}\n".encode())
    proc.stdin.close()
    assert proc.wait(timeout=10) == 0
    assert child.wait(timeout=5) == -signal.SIGKILL

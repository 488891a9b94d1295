"""The supervisor's reaper: a small process that outlives a killed supervisor long enough to stop
every node's process group, grandchildren included.

The supervisor (:mod:`train_advisory.app.supervisor`) starts it first, in a session of its own,
and writes to its stdin one line per node process group: ``+PGID`` when the node starts, ``-PGID``
once the group is gone. When stdin ends — the supervisor exited, however it died, SIGKILL
included, since the kernel closes its end of the pipe — the reaper sends SIGTERM to every group
still listed, waits up to ``grace_s`` (its argument) for them to empty, sends SIGKILL to what is
left, and exits. It ignores SIGINT, SIGTERM and SIGHUP (a Ctrl-C or a terminal hang-up reaches
the supervisor, which stops the nodes itself).

Standard library only, run as ``python -I -S reaper.py GRACE_S``: it must start in milliseconds and
need nothing from the environment.
"""

from __future__ import annotations

import os
import signal
import sys
import time


def group_members(pgid: int) -> list[int]:
    """The live (not zombie) processes of process group ``pgid``, from /proc; where /proc cannot
    be read, ``[pgid]`` if the group exists at all."""
    members = []
    try:
        entries = os.listdir("/proc")
    except OSError:
        try:
            os.killpg(pgid, 0)
            return [pgid]
        except OSError:
            return []
    for entry in entries:
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat", "rb") as fh:
                stat = fh.read()
        except OSError:
            continue
        # pid (comm) state ppid pgrp ...: comm may hold spaces and parentheses, so split after the last ')'
        fields = stat[stat.rfind(b")") + 2:].split()
        if len(fields) >= 3 and int(fields[2]) == pgid and fields[0] not in (b"Z", b"X"):
            members.append(int(entry))
    return members


def stop_groups(groups, grace_s: float, first=signal.SIGTERM) -> None:
    """``first`` to every group, then SIGKILL to those not empty after ``grace_s``."""
    groups = list(groups)
    for pgid in groups:
        try:
            os.killpg(pgid, first)
        except OSError:
            pass
    deadline = time.monotonic() + grace_s
    while time.monotonic() < deadline and any(group_members(g) for g in groups):
        time.sleep(0.05)
    for pgid in groups:
        try:
            os.killpg(pgid, signal.SIGKILL)
        except OSError:
            pass


def main(argv: list[str]) -> int:
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, signal.SIG_IGN)
    grace_s = float(argv[1]) if len(argv) > 1 else 5.0
    groups: set[int] = set()
    for line in sys.stdin:   # until EOF: the supervisor is gone, or done
        line = line.strip()
        if len(line) > 1 and line[0] in "+-" and line[1:].isdigit():
            (groups.add if line[0] == "+" else groups.discard)(int(line[1:]))
    if groups:
        stop_groups(groups, grace_s)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))

"""What each node of a running stack holds: resident memory, threads and open file descriptors,
read from ``/proc`` (Linux), sampled at each arrival of a day of service (:class:`ArrivalWatch`).
A node whose memory, threads or descriptors grow from one journey to the next leaks."""

from __future__ import annotations

import json
import os
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["ArrivalWatch", "NodeResources", "growth_pct", "node_resources"]


@dataclass(frozen=True)
class NodeResources:
    """One process's resident memory (MB), thread count and open file descriptors."""

    rss_mb: float
    threads: int
    open_fds: int


def node_resources(pid: int) -> NodeResources | None:
    """The resources of process ``pid`` now; None when it is gone (or /proc cannot say)."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
        fds = len(os.listdir(f"/proc/{pid}/fd"))
    except OSError:
        return None
    fields = dict(line.split(":", 1) for line in status.splitlines() if ":" in line)
    try:
        rss_kb = float(fields["VmRSS"].split()[0])
        threads = int(fields["Threads"])
    except (KeyError, ValueError, IndexError):
        return None
    return NodeResources(rss_kb / 1024.0, threads, fds)


def growth_pct(values: list[float]) -> float | None:
    """How much the last value exceeds the first, in % of the first (None with fewer than two)."""
    if len(values) < 2 or values[0] <= 0:
        return None
    return 100.0 * (values[-1] - values[0]) / values[0]


@dataclass
class ArrivalWatch:
    """A thread that samples every node (``pids()``: name -> pid) each time the simulated train's
    summary file lists one more arrival (it is rewritten atomically at each)."""

    summary_file: str
    pids: Callable[[], dict[str, int]]
    poll_s: float = 0.2
    samples: dict[str, list[NodeResources]] = field(default_factory=dict)   # per node, one per arrival
    arrivals: int = 0

    def __post_init__(self):
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="arrival-watch", daemon=True)

    def __enter__(self) -> ArrivalWatch:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)

    def _arrivals_so_far(self) -> int:
        try:
            return len(json.loads(Path(self.summary_file).read_text()).get("journeys", []))
        except (OSError, ValueError, AttributeError):
            return self.arrivals   # not written yet (or being replaced): nothing new

    def _run(self) -> None:
        while not self._stop.wait(self.poll_s):
            n = self._arrivals_so_far()
            if n > self.arrivals:
                self.arrivals = n
                for name, pid in sorted(self.pids().items()):
                    sample = node_resources(pid)
                    if sample is not None:
                        self.samples.setdefault(name, []).append(sample)

    def report(self) -> dict:
        """``rss_mb``, ``threads``, ``open_fds`` (per node, one value per arrival) and
        ``growth_pct`` (per node and measure, first arrival to last)."""
        out: dict = {"rss_mb": {}, "threads": {}, "open_fds": {}, "growth_pct": {}}
        for name, samples in self.samples.items():
            for key in ("rss_mb", "threads", "open_fds"):
                out[key][name] = [round(getattr(s, key), 1) if key == "rss_mb" else getattr(s, key)
                                  for s in samples]
            out["growth_pct"][name] = {key: growth_pct([float(getattr(s, key)) for s in samples])
                                       for key in ("rss_mb", "threads", "open_fds")}
        return out

"""ROS_DOMAIN_IDs for tests that cannot collide: each one handed out is held by an exclusive lock
on a file (``flock``) until the test ends, so no other test of this pytest run, of another pytest
run on this machine, or of a benchmark that takes the same locks, gets it meanwhile.

A test that publishes over DDS takes its domains from the ``ros_domain`` / ``ros_domains``
fixtures (tests/conftest.py), never a number of its own.
"""

from __future__ import annotations

import fcntl
import os
import tempfile
from pathlib import Path

# 0-101 are the domains whose DDS ports fit under Linux's ephemeral range for every participant
# (the ROS 2 documentation's "domain ID" page); 0 is the default a user's own stack runs on.
FIRST, LAST = 1, 101
LOCK_DIR = Path(os.environ.get("TRAIN_ADVISORY_DOMAIN_LOCKS", Path(tempfile.gettempdir()) / "train-advisory-domains"))


class DomainsExhausted(RuntimeError):
    """Every domain is held."""


class DomainLease:
    """Domains held by this process until :meth:`release`."""

    def __init__(self, lock_dir: Path = LOCK_DIR):
        self.lock_dir = lock_dir
        self._held: dict[int, int] = {}   # domain -> open lock file descriptor

    @property
    def domains(self) -> list[int]:
        return sorted(self._held)

    def take(self) -> int:
        """The lowest domain no one holds, now held by this lease."""
        self.lock_dir.mkdir(parents=True, exist_ok=True)
        for domain in range(FIRST, LAST + 1):
            if domain in self._held:
                continue
            fd = os.open(self.lock_dir / f"{domain}.lock", os.O_RDWR | os.O_CREAT, 0o666)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)
                continue
            self._held[domain] = fd
            return domain
        raise DomainsExhausted(f"every ROS domain {FIRST}-{LAST} is held (lock files in {self.lock_dir})")

    def release(self) -> None:
        for fd in self._held.values():
            os.close(fd)      # closing the descriptor drops the lock
        self._held.clear()

"""The tests' ROS domain allocator (tests/ros_domains.py): no two holders, in this process or
another, get the same domain; a released one is free again."""

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from ros_domains import FIRST, LAST, DomainLease, DomainsExhausted

TESTS = Path(__file__).resolve().parent


def test_two_leases_never_share_a_domain_and_a_released_one_is_free_again(tmp_path):
    a, b = DomainLease(tmp_path), DomainLease(tmp_path)
    got = [a.take(), b.take(), a.take(), b.take()]
    assert len(set(got)) == 4 and all(FIRST <= d <= LAST for d in got)
    released = a.domains
    a.release()
    assert b.take() in released


def test_a_domain_held_by_another_process_is_skipped_until_that_process_ends(tmp_path):
    holder = subprocess.Popen([sys.executable, "-c", textwrap.dedent(f"""
        import time
        from pathlib import Path
        from ros_domains import DomainLease
        print(DomainLease(Path({str(tmp_path)!r})).take(), flush=True)
        time.sleep(60)
    """)], stdout=subprocess.PIPE, text=True, env={"PYTHONPATH": str(TESTS)})
    try:
        held = int(holder.stdout.readline())
        mine = DomainLease(tmp_path)
        assert mine.take() != held
        mine.release()
    finally:
        holder.kill()
        holder.wait()
    after = DomainLease(tmp_path)
    assert after.take() == held     # its lock went with the process
    after.release()


def test_when_every_domain_is_held_the_error_says_where_the_locks_are(tmp_path):
    lease = DomainLease(tmp_path)
    for _ in range(FIRST, LAST + 1):
        lease.take()
    with pytest.raises(DomainsExhausted, match=str(tmp_path)):
        DomainLease(tmp_path).take()
    lease.release()

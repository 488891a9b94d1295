import os

import pytest

# ROS runs on loopback only, in tests and CI (see README); set before any rclpy import.
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

from factories import bundled_setup  # noqa: E402
from ros_domains import DomainLease  # noqa: E402

from train_advisory.sim.simulator import Simulator  # noqa: E402


@pytest.fixture(scope="session")
def bundled():
    journey, line, train = bundled_setup()
    route = journey.route(line)
    return {"journey": journey, "line": route.line, "train": train, "origin_m": route.origin_m,
            "destination_m": route.destination_m, "sim": Simulator(route.line, train)}


@pytest.fixture
def ros_domains():
    """``take()`` -> a ROS_DOMAIN_ID no other test holds (tests/ros_domains.py), held until this test ends."""
    lease = DomainLease()
    yield lease.take
    lease.release()


@pytest.fixture
def ros_domain(ros_domains) -> int:
    """One ROS_DOMAIN_ID of this test's own (tests that need more take them from ``ros_domains``)."""
    return ros_domains()


@pytest.fixture(scope="module")
def module_ros_domain():
    """A ROS_DOMAIN_ID for a module-scoped fixture (a bridge shared by the module's tests)."""
    lease = DomainLease()
    yield lease.take()
    lease.release()

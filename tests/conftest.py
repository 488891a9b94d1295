import os

import pytest

# ROS runs on loopback only, in tests and CI (see README); set before any rclpy import.
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

from factories import bundled_setup  # noqa: E402

from train_advisory.sim.simulator import Simulator  # noqa: E402


@pytest.fixture(scope="session")
def bundled():
    journey, line, train = bundled_setup()
    route = journey.route(line)
    return {"journey": journey, "line": route.line, "train": train, "origin_m": route.origin_m,
            "destination_m": route.destination_m, "sim": Simulator(route.line, train)}

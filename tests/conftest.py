import os

import pytest

# ROS runs on loopback only, in tests and CI (see README); set before any rclpy import.
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

from factories import bundled_setup  # noqa: E402

from train_advisory.sim.simulator import Simulator  # noqa: E402


@pytest.fixture(scope="session")
def bundled():
    journey, line, train = bundled_setup()
    origin, destination = journey.positions_m(line)
    return {"journey": journey, "line": line, "train": train, "origin_m": origin, "destination_m": destination,
            "sim": Simulator(line, train)}

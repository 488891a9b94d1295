"""A day of service in one stack: ``demo --service 2`` runs the default journey and its return
without a restart; the replanner and the simulated train turn at the terminus. Real processes
over DDS (ROS_DOMAIN_ID 72); about four minutes."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("rclpy")
from browser import free_port  # noqa: E402

BIN = Path(sys.executable).parent
NODES = {"replanner", "rosbridge", "simulated_train", "wind"}
pytestmark = pytest.mark.slow


def test_a_day_of_two_journeys_runs_in_one_stack_each_on_time_and_no_node_grows():
    proc = subprocess.run([str(BIN / "train-advisory"), "demo", "--service", "2", "--json", "--port",
                           str(free_port())], capture_output=True, text=True, timeout=900,
                          env={**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "ROS_DOMAIN_ID": "72"})
    assert proc.returncode == 0, proc.stderr[-3000:]
    day = json.loads(proc.stdout)
    assert day["arrived_within_tolerances"] and day["problems"] == [], day["problems"]
    out, back = day["journeys"]
    assert (out["journey_id"], back["journey_id"]) == ("besancon_belfort", "belfort_besancon")
    for j in (out, back):
        assert abs(j["arrival_time_error_s"]) <= 10.0 and abs(j["final_position_error_m"]) <= 15.0, j
        assert j["saving_pct"] > 5.0 and j["planned_saving_pct"] is not None, j
    # the return departs from the platform the first journey stopped at, after the turnaround
    assert back["departure_time_s"] == pytest.approx(out["arrival_time_s"] + 120.0)
    assert abs(back["final_position_m"] - 51_900.0) <= 15.0 and abs(out["final_position_m"] - 131_000.0) <= 15.0
    assert "turned: journey belfort_besancon" in proc.stderr, proc.stderr[-3000:]
    # what each node held at each arrival, and none of it grew from the first to the last
    assert set(day["rss_mb"]) == NODES, day["rss_mb"]
    for node in NODES:
        assert len(day["rss_mb"][node]) == 2 and len(day["threads"][node]) == 2 and len(day["open_fds"][node]) == 2
        for measure, growth in day["growth_pct"][node].items():
            assert growth is not None and growth <= 5.0, (node, measure, day[measure][node])
    assert day["saving_pct"] == pytest.approx(
        100 * (1 - (out["net_energy_kwh"] + back["net_energy_kwh"]) / (out["baseline_energy_kwh"]
                                                                        + back["baseline_energy_kwh"])))

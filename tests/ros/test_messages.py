"""The train_advisory_msgs interfaces, built from msg/ with cmake, over real DDS between processes."""

import os
import subprocess
import sys
import textwrap

import pytest

rclpy = pytest.importorskip("rclpy")
msgs = pytest.importorskip("train_advisory_msgs.msg")

EXPECTED = {
    "TrainState": {"header": "std_msgs/Header", "position_m": "double", "speed_mps": "double"},
    "EnergyMeter": {"header": "std_msgs/Header", "consumed_j": "double", "regenerated_j": "double"},
    "WindProfile": {"header": "std_msgs/Header", "position_m": "sequence<double>",
                    "along_track_mps": "sequence<double>"},
    "RunInfo": {"header": "std_msgs/Header", "run_id": "string", "line_id": "string", "train_id": "string",
                "mass_kg": "double", "departure_position_m": "double", "arrival_position_m": "double",
                "scheduled_running_time_s": "double"},
}


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_messages_have_exactly_the_contract_fields(name):
    cls = getattr(msgs, name)
    assert cls.get_fields_and_field_types() == EXPECTED[name]


PUBLISHER = textwrap.dedent("""
    import sys, time, rclpy
    from train_advisory_msgs.msg import TrainState
    rclpy.init()
    node = rclpy.create_node("test_state_publisher")
    pub = node.create_publisher(TrainState, "/train/state", 10)
    deadline = time.monotonic() + 20
    i = 0
    while time.monotonic() < deadline and pub.get_subscription_count() == 0:
        rclpy.spin_once(node, timeout_sec=0.05)
    for i in range(40):
        msg = TrainState(position_m=1000.0 + i, speed_mps=42.5)
        msg.header.frame_id = "line"
        pub.publish(msg)
        rclpy.spin_once(node, timeout_sec=0.05)
    node.destroy_node()
    rclpy.shutdown()
""")


def test_a_train_state_travels_between_two_processes(ros_domain):
    env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "ROS_DOMAIN_ID": str(ros_domain)}
    received = []
    proc = subprocess.Popen([sys.executable, "-c", PUBLISHER], env=env)
    try:
        code = textwrap.dedent("""
            import time, rclpy
            from train_advisory_msgs.msg import TrainState
            rclpy.init()
            node = rclpy.create_node("test_state_listener")
            got = []
            node.create_subscription(TrainState, "/train/state", got.append, 10)
            deadline = time.monotonic() + 25
            while time.monotonic() < deadline and len(got) < 5:
                rclpy.spin_once(node, timeout_sec=0.1)
            print(len(got), got[-1].position_m if got else -1, got[-1].speed_mps if got else -1,
                  got[-1].header.frame_id if got else "")
        """)
        out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60)
        received = out.stdout.split()
    finally:
        proc.wait(timeout=60)
    assert len(received) == 4, out.stderr
    assert int(received[0]) >= 5
    assert float(received[1]) >= 1000.0 and float(received[2]) == 42.5 and received[3] == "line"

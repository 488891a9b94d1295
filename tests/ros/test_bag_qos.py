"""QoS in bags, over real DDS on loopback: the recorder stores what the publishers offer (as
``ros2 bag record`` does) and the bag player replays with what the bag recorded (as ``ros2 bag
play`` does), so a topic published latched stays latched through a recording and a replay, even
one the topic contract does not know."""

import signal
import subprocess

import pytest

rclpy = pytest.importorskip("rclpy")
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from ros_support import BIN, Probe, env_for, start_recorder  # noqa: E402
from std_msgs.msg import String  # noqa: E402

from train_advisory.io.bag import recorded_qos  # noqa: E402

CUSTOM = "/custom/latched"     # outside the topic contract: the contract would make it a stream
OFFERED = QoSProfile(depth=3, durability=DurabilityPolicy.TRANSIENT_LOCAL, reliability=ReliabilityPolicy.RELIABLE)


def test_a_latched_topic_outside_the_contract_is_recorded_and_replayed_latched(ros_domains, tmp_path):
    domain_0, domain_1 = ros_domains(), ros_domains()
    from rosbags.rosbag2 import Reader

    out = tmp_path / "run"
    rec = start_recorder(out, domain_0, f"topics:=[{CUSTOM},/train/state]")
    probe = Probe(domain_0)
    try:
        latched = probe.node.create_publisher(String, CUSTOM, OFFERED)
        latched.publish(String(data="the only message"))   # before the recorder has subscribed
        assert probe.spin_until(lambda: latched.get_subscription_count() > 0, 30), "the recorder did not subscribe"
        probe.spin_until(lambda: False, 1.5)   # the latched message reaches the late subscriber
    finally:
        probe.close()
        rec.send_signal(signal.SIGINT)
        log = rec.communicate(timeout=30)[0]
    assert rec.returncode == 0, log

    with Reader(out) as reader:
        conns = {c.topic: c for c in reader.connections}
        assert CUSTOM in conns, log
        assert sum(1 for c, _, _ in reader.messages() if c.topic == CUSTOM) == 1
        spec = recorded_qos(conns[CUSTOM].ext.offered_qos_profiles)
    # durability and reliability travel with discovery; the history depth is the publisher's own
    # setting, not announced (ros2 bag record cannot know it either)
    assert spec is not None and spec.durability == "transient_local" and spec.reliability == "reliable"

    # replayed: a subscriber that joins after the message went out still gets it (a stream would not)
    probe = Probe(domain_1)
    got = []
    player = subprocess.Popen([str(BIN / "train-advisory-bag-player"), "--ros-args", "-p", f"bag:={out}",
                               "-p", "exit_at_end:=false"], env=env_for(domain_1), stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True)
    try:
        probe.spin_until(lambda: False, 4.0)   # the player has published its one message before we subscribe
        probe.node.create_subscription(String, CUSTOM, lambda m: got.append(m.data),
                                       QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL))
        assert probe.spin_until(lambda: bool(got), 15), "the replay did not keep the recorded QoS"
    finally:
        probe.close()
        player.send_signal(signal.SIGINT)
        player.communicate(timeout=30)
    assert got == ["the only message"]


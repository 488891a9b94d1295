"""The QoS a bag records and the QoS it is replayed with (no DDS): rosbag2's
``offered_qos_profiles`` written by the project's writer and read back by rosbags."""

from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import Reader

from train_advisory.io import resources, topics
from train_advisory.io.bag import MAX_PLAYBACK_DEPTH, BagWriter, recorded_qos
from train_advisory.io.topics import QosSpec


def _offered(tmp_path, offer=None):
    bag = BagWriter(tmp_path / "bag")
    if offer:
        bag.offer(*offer)
    bag.write("/wind/forecast", "train_advisory_msgs/msg/WindProfile", 10, b"\x00\x01\x00\x00" + bytes(16))
    bag.write("/train/state", "train_advisory_msgs/msg/TrainState", 11, b"\x00\x01\x00\x00" + bytes(40))
    bag.write("/custom/x", "train_advisory_msgs/msg/TrainState", 12, b"\x00\x01\x00\x00" + bytes(40))
    bag.close()
    with Reader(tmp_path / "bag") as reader:
        return {c.topic: recorded_qos(c.ext.offered_qos_profiles) for c in reader.connections}


def test_the_writer_stores_the_contract_qos_and_it_reads_back(tmp_path):
    got = _offered(tmp_path)
    assert got["/wind/forecast"] == topics.WIND.qos and got["/wind/forecast"].durability == "transient_local"
    assert got["/train/state"] == topics.STATE.qos and got["/train/state"].durability == "volatile"
    assert got["/custom/x"] == topics.STREAM_QOS


def test_what_the_publishers_offered_wins_over_the_contract(tmp_path):
    offered = QosSpec(depth=7, durability="transient_local", reliability="best_effort")
    got = _offered(tmp_path, ("/custom/x", [offered]))
    assert got["/custom/x"] == offered
    assert got["/train/state"] == topics.STATE.qos


def _qos(depth=1, durability=QosDurability.VOLATILE, history=QosHistory.KEEP_LAST,
         reliability=QosReliability.RELIABLE):
    zero = QosTime(0, 0)
    return Qos(history, depth, reliability, durability, zero, zero, QosLiveliness.AUTOMATIC, zero, False)


def test_the_bundled_runs_carry_their_qos():
    """Regenerated with the QoS stored: ``ros2 bag play`` replays the forecast and run info latched."""
    for run in resources.bundled_runs()[0] + resources.bundled_runs()[1]:
        with Reader(run) as reader:
            got = {c.topic: recorded_qos(c.ext.offered_qos_profiles) for c in reader.connections}
        assert got[topics.WIND.name].durability == got[topics.RUN_INFO.name].durability == "transient_local", run
        assert got[topics.STATE.name].durability == got[topics.ENERGY.name].durability == "volatile", run


def test_a_bag_without_qos_and_a_hostile_profile_fall_back_or_are_bounded():
    # a bag written before QoS was stored (offered_qos_profiles: []): None, the player uses the contract
    assert recorded_qos([]) is None and recorded_qos(None) is None
    assert recorded_qos("not a list") is None and recorded_qos([object()]) is None
    assert recorded_qos([_qos(depth=10**12)]).depth == MAX_PLAYBACK_DEPTH
    assert recorded_qos([_qos(depth=0)]).depth == 1
    assert recorded_qos([_qos(durability=QosDurability.UNKNOWN)]) is None
    # two publishers, one latched: replayed latched, so a late subscriber still gets it
    both = recorded_qos([_qos(), _qos(durability=QosDurability.TRANSIENT_LOCAL)])
    assert both.durability == "transient_local"

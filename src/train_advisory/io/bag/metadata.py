"""A rosbag2 folder's metadata and QoS: the type store for this project's messages,
``metadata.yaml`` (version 9, storage mcap, one MCAP file) as rosbag2 writes it, the MCAP file a
folder holds, and the QoS profiles a bag stores per topic (``offered_qos_profiles``): what this
project's writer stores and what a player replays a topic with, as ``ros2 bag play`` does.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from train_advisory.errors import InputError
from train_advisory.io import topics
from train_advisory.io.checker import dump_yaml_text, read_input
from train_advisory.io.resources import msg_dir

STATE_KEY = "train_advisory.recording"   # in metadata.yaml's custom_data: how the recording ended


def typestore():
    """ROS 2 Jazzy's standard types plus train_advisory_msgs, registered from the .msg files."""
    store = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for path in sorted(msg_dir().glob("*.msg")):
        types.update(get_types_from_msg(path.read_text(), f"train_advisory_msgs/msg/{path.stem}"))
    store.register(types)
    return store


def offered_qos(topic: str, offered: list[topics.QosSpec] | None = None) -> list[dict]:
    """The QoS profiles offered on a topic as rosbag2 v9 writes them (``offered_qos_profiles``):
    ``offered`` (one per publisher, as a recorder saw them), else the topic contract's (a topic
    outside it is a stream). ``ros2 bag play`` then replays latched topics latched."""
    if not offered:
        offered = [topics.BY_NAME[topic].qos if topic in topics.BY_NAME else topics.STREAM_QOS]
    zero = {"sec": 0, "nsec": 0}
    return [{"history": spec.history, "depth": spec.depth, "reliability": spec.reliability,
             "durability": spec.durability, "deadline": dict(zero), "lifespan": dict(zero),
             "liveliness": "automatic", "liveliness_lease_duration": dict(zero),
             "avoid_ros_namespace_conventions": False} for spec in offered]


MAX_PLAYBACK_DEPTH = 1000   # a recorded history depth above this is replayed with this depth


def recorded_qos(profiles) -> topics.QosSpec | None:
    """The QoS to replay a connection with, from its recorded ``offered_qos_profiles`` (rosbags'
    ``Qos`` objects, as ``ros2 bag record`` and this project's writer store them): what ``ros2 bag
    play`` does, so a topic recorded latched is replayed latched. ``None`` when the bag recorded
    none (a bag from a writer that stores no QoS) or the profile is not one a publisher can offer
    (unknown policies): the caller falls back to the topic contract. Several publishers: the
    first profile, made transient-local if any of them was (a late subscriber still gets it)."""
    if not isinstance(profiles, (list, tuple)) or not profiles:
        return None
    try:
        first = profiles[0]
        history = first.history.name.lower()
        reliability = first.reliability.name.lower()
        durability = "transient_local" if any(p.durability.name == "TRANSIENT_LOCAL" for p in profiles) \
            else first.durability.name.lower()
        depth = int(first.depth)
    except (AttributeError, TypeError, ValueError, OverflowError):
        return None
    if history == "system_default":
        history = "keep_last"
    if reliability == "system_default":
        reliability = "reliable"
    if durability == "system_default":
        durability = "volatile"
    if history not in ("keep_last", "keep_all") or reliability not in ("reliable", "best_effort") or \
            durability not in ("transient_local", "volatile"):
        return None
    depth = min(max(depth, 1), MAX_PLAYBACK_DEPTH)
    return topics.QosSpec(depth=depth, durability=durability, reliability=reliability, history=history)


# -- metadata.yaml --------------------------------------------------------------------------------
@dataclass
class TopicCount:
    """One connection of a bag, as metadata.yaml lists it."""

    topic: str
    msgtype: str
    serialization_format: str = "cdr"
    offered_qos_profiles: list = field(default_factory=list)
    type_description_hash: str = ""
    message_count: int = 0


def metadata_text(mcap_name: str, connections: list[TopicCount], start_ns: int | None, end_ns: int | None,
                  custom_data: dict[str, str] | None = None) -> str:
    """metadata.yaml (rosbag2 version 9, storage mcap) for one MCAP file."""
    count = sum(c.message_count for c in connections)
    start = int(start_ns) if count and start_ns is not None else 0
    duration = max(0, int(end_ns) - start) if count and end_ns is not None else 0
    doc = {"rosbag2_bagfile_information": {
        "version": 9,
        "storage_identifier": "mcap",
        "relative_file_paths": [mcap_name],
        "duration": {"nanoseconds": duration},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": count,
        "topics_with_message_count": [
            {"topic_metadata": {"name": c.topic, "type": c.msgtype, "serialization_format": c.serialization_format,
                                "offered_qos_profiles": c.offered_qos_profiles,
                                "type_description_hash": c.type_description_hash},
             "message_count": c.message_count}
            for c in connections],
        "compression_format": "",
        "compression_mode": "",
        "files": [{"path": mcap_name, "starting_time": {"nanoseconds_since_epoch": start},
                   "duration": {"nanoseconds": duration}, "message_count": count}],
        "custom_data": dict(custom_data) if custom_data else None,
        "ros_distro": "jazzy",
    }}
    return dump_yaml_text(doc, default_flow_style=False)



def read_metadata(folder: Path) -> dict:
    """The ``rosbag2_bagfile_information`` of a folder's metadata.yaml; {} when it is missing or unreadable."""
    try:
        doc, _ = read_input(folder / "metadata.yaml", "yaml")
        info = doc["rosbag2_bagfile_information"]
        return info if isinstance(info, dict) else {}
    except (InputError, KeyError):
        return {}

def mcap_file_of(folder: Path) -> Path:
    """The MCAP file of a bag folder (the one metadata.yaml names, else the only one there)."""
    meta = read_metadata(folder)
    names = [Path(str(n)).name for n in meta.get("relative_file_paths") or []]
    named = [folder / n for n in names if (folder / n).is_file()]
    found = named or sorted(p for p in folder.glob("*.mcap") if not p.name.startswith("."))
    if not found:
        raise InputError(str(folder), None, "no MCAP file in the bag folder")
    if len(found) > 1:
        raise InputError(str(folder), None, f"{len(found)} MCAP files ({', '.join(p.name for p in found)}): "
                                            "reindex handles a bag of one file")
    return found[0]


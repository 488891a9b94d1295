"""rosbag2 folders (metadata.yaml v9 + one MCAP file, CDR): the type store for this project's
messages, and a writer that records raw CDR messages as they arrive. No ROS imports."""

from __future__ import annotations

from pathlib import Path

from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from train_advisory.io.resources import msg_dir


def typestore():
    """ROS 2 Jazzy's standard types plus train_advisory_msgs, registered from the .msg files."""
    store = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for path in sorted(msg_dir().glob("*.msg")):
        types.update(get_types_from_msg(path.read_text(), f"train_advisory_msgs/msg/{path.stem}"))
    store.register(types)
    return store


class BagWriter:
    """Write raw CDR messages into a new rosbag2 MCAP folder (rosbags' writer, version 9, the
    layout ``ros2 bag play`` reads). Connections are added on first use of a topic."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.store = typestore()
        self.writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        self.writer.open()
        self.connections = {}
        self.counts: dict[str, int] = {}

    def write(self, topic: str, msgtype: str, timestamp_ns: int, data: bytes) -> None:
        conn = self.connections.get(topic)
        if conn is None:
            conn = self.connections[topic] = self.writer.add_connection(topic, msgtype, typestore=self.store)
        self.writer.write(conn, int(timestamp_ns), bytes(data))
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def close(self) -> None:
        self.writer.close()

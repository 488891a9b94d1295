"""The recorder node: chosen topics into a rosbag2 MCAP folder (raw CDR, header-less topics
stamped with the receive time). Each topic is subscribed with the QoS of the stack's topic
contract (:mod:`train_advisory.io.topics`): latched or stream; a topic outside the contract as a
stream."""

from __future__ import annotations

import threading

from rclpy.node import Node

from train_advisory.io import topics
from train_advisory.io.rosbag import BagWriter
from train_advisory.ros.common import ParameterSpec, declare, qos_for, spin_node
from train_advisory.ros.msg_json import message_class

PARAMS = {
    "output_dir": ParameterSpec("", "new rosbag2 folder to write (must not exist)",
                                check=lambda v: None if v else "required"),
    "topics": ParameterSpec([topics.STATE.name, topics.ENERGY.name, topics.WIND.name, topics.ADVICE.name],
                            "topics to record"),
}


class RecorderNode(Node):
    def __init__(self):
        super().__init__("recorder")
        self.p = declare(self, PARAMS)
        self.bag = BagWriter(self.p["output_dir"])
        self.lock = threading.Lock()
        self.subscribed: set[str] = set()
        self.create_timer(0.5, self.discover)
        self.get_logger().info(f"recording {', '.join(self.p['topics'])} to {self.p['output_dir']}")

    def discover(self):
        for topic, types in self.get_topic_names_and_types():
            if topic in self.p["topics"] and topic not in self.subscribed and types:
                type_name = types[0]
                self.create_subscription(message_class(type_name), topic,
                                         lambda data, t=topic, m=type_name: self.on_message(t, m, data),
                                         qos_for(topic), raw=True)
                self.subscribed.add(topic)

    def on_message(self, topic, type_name, data: bytes):
        with self.lock:
            self.bag.write(topic, type_name, self.get_clock().now().nanoseconds, data)

    def destroy_node(self):
        with self.lock:
            self.bag.close()
        self.get_logger().info(f"wrote {sum(self.bag.counts.values())} messages: {self.bag.counts}")
        return super().destroy_node()


def main() -> int:
    return spin_node(RecorderNode, threads=2)

"""The recorder node: chosen topics into a rosbag2 MCAP folder (raw CDR, header-less topics
stamped with the receive time). Each topic is subscribed with the QoS of the stack's topic
contract (:mod:`train_advisory.io.topics`): latched or stream; a topic outside the contract as a
stream.

Crash-safe (:class:`~train_advisory.io.bag.BagWriter`): metadata.yaml is written at the start
and kept current, and the data is written out and fsynced every ``flush_period_s`` (at most a
second), so after a SIGKILL or a power loss ``train-advisory bag-reindex FOLDER`` gives back all
but about the last second. A recorder restarted on an existing folder (the stack restarts a node
that died) records into a new folder with a suffix (``run_1``, ``run_2``...) instead of failing.
A write error (a full disk, a file-size limit) stops the recording without a traceback: the bag
keeps what was written before and stays readable, and ``/diagnostics`` reports the error (status
``train_advisory/recorder``, level ERROR) for as long as the node runs.
"""

from __future__ import annotations

import threading
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from train_advisory.errors import InputError
from train_advisory.io import topics
from train_advisory.io.bag import BagWriter
from train_advisory.ros.common import (
    STREAM,
    TOPIC_DIAGNOSTICS,
    ParameterSpec,
    declare,
    qos_spec,
    recording_qos,
    spin_node,
    to_stamp,
)
from train_advisory.ros.msg_json import message_class

DIAGNOSTIC_NAME = "train_advisory/recorder"

PARAMS = {
    "output_dir": ParameterSpec("", "rosbag2 folder to write; if it exists, a new one with a suffix (_1, _2...)",
                                check=lambda v: None if v else "required"),
    "topics": ParameterSpec([topics.STATE.name, topics.ENERGY.name, topics.WIND.name, topics.ADVICE.name],
                            "topics to record"),
    "flush_period_s": ParameterSpec(0.5, "write the data out (fsync) and rewrite metadata.yaml this often, s",
                                    low=0.05, high=1.0),
}


class RecorderNode(Node):
    def __init__(self):
        super().__init__("recorder")
        self.p = declare(self, PARAMS)
        requested = Path(self.p["output_dir"])
        try:
            self.bag = BagWriter(requested, flush_period_s=self.p["flush_period_s"], suffix_if_exists=True)
        except OSError as exc:
            raise InputError(f"{self.get_name()}.output_dir", None, f"cannot record to {requested}: {exc}") from exc
        self.lock = threading.Lock()
        self.subscribed: set[str] = set()
        self.dropped = 0              # messages received after a write error stopped the recording
        self.pub_diag = self.create_publisher(DiagnosticArray, TOPIC_DIAGNOSTICS, STREAM)
        self.create_timer(0.5, self.discover)
        # wall-clock timers: the data goes to disk even when a simulated clock stands still
        wall = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(self.p["flush_period_s"] / 2, self.flush, clock=wall)
        self.create_timer(1.0, self.publish_diagnostics, clock=wall)
        if self.bag.path != requested:
            self.get_logger().warning(f"{requested} exists already (a restarted recorder?): recording to "
                                      f"{self.bag.path} instead")
        self.get_logger().info(f"recording {', '.join(self.p['topics'])} to {self.bag.path}")

    def discover(self):
        for topic, types in self.get_topic_names_and_types():
            if topic in self.p["topics"] and topic not in self.subscribed and types:
                type_name = types[0]
                # what the publishers offer goes into the bag, as ros2 bag record stores it
                offered = [qos_spec(info.qos_profile) for info in self.get_publishers_info_by_topic(topic)]
                with self.lock:
                    self.bag.offer(topic, offered)
                self.create_subscription(message_class(type_name), topic,
                                         lambda data, t=topic, m=type_name: self.on_message(t, m, data),
                                         recording_qos(topic, offered), raw=True)
                self.subscribed.add(topic)

    def on_message(self, topic, type_name, data: bytes):
        with self.lock:
            if self.bag.error or self.bag.closed:
                self.dropped += 1
                return
            try:
                self.bag.write(topic, type_name, self.get_clock().now().nanoseconds, data)
            except OSError as exc:
                self.stopped(exc)

    def flush(self):
        with self.lock:
            try:
                self.bag.tick()
            except OSError as exc:
                self.stopped(exc)

    def stopped(self, exc: OSError):
        """A write error stopped the recording (the bag is closed at its last flush); the caller holds the lock."""
        self.get_logger().error(f"{exc}; {self.bag.path} stays readable")
        self.publish_diagnostics()

    def publish_diagnostics(self):
        bag = self.bag
        on_disk = sum(bag.durable_counts.values())
        if bag.error:
            level = DiagnosticStatus.ERROR
            message = (f"write error: {bag.error}; recording stopped, {bag.path} keeps the {on_disk} messages "
                       f"written before (readable)")
        else:
            level = DiagnosticStatus.OK
            message = f"recording to {bag.path}: {on_disk} messages on disk"
        status = DiagnosticStatus(level=level, name=DIAGNOSTIC_NAME, message=message, hardware_id="das")
        status.values = [KeyValue(key=k, value=str(v)) for k, v in (
            ("output_dir", bag.path), ("messages", sum(bag.counts.values())), ("messages_on_disk", on_disk),
            ("dropped_after_error", self.dropped), ("error", bag.error or ""))]
        arr = DiagnosticArray()
        arr.header.stamp = to_stamp(self.get_clock().now().nanoseconds * 1e-9)
        arr.status = [status]
        self.pub_diag.publish(arr)

    def destroy_node(self):
        with self.lock:
            try:
                self.bag.close()
            except OSError as exc:
                self.get_logger().error(f"{exc}; {self.bag.path} stays readable")
        state = f"stopped by a write error ({self.bag.error})" if self.bag.error else "complete"
        self.get_logger().info(f"wrote {sum(self.bag.durable_counts.values())} messages to {self.bag.path} "
                               f"({state}): {self.bag.durable_counts}")
        return super().destroy_node()


def main() -> int:
    return spin_node(RecorderNode, threads=1)

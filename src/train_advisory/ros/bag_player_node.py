"""The bag player: replays a rosbag2 folder (metadata.yaml + MCAP, CDR) with ``/clock``.

Messages are published as raw CDR in bag-time order, paced at ``rate`` times real time, from
``start_offset_s`` into the bag; ``/clock`` follows the bag time so nodes with ``use_sim_time``
see the recorded time. Every topic is published with the QoS recorded in the bag (its
``offered_qos_profiles``, as ``ros2 bag play`` does: a topic recorded latched is replayed latched,
so subscribers that join late still get it); a bag that recorded none (written before QoS was
stored) gets the stack's topic contract (:mod:`train_advisory.io.topics`): the latched ones (run
info, wind forecast, journey, plans) latched, the rest, and topics outside the contract, as
streams. Latched topics before ``start_offset_s`` are still delivered.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosbags.rosbag2 import Reader
from rosgraph_msgs.msg import Clock as ClockMsg

from train_advisory.errors import InputError
from train_advisory.io import topics
from train_advisory.io.bag import recorded_qos
from train_advisory.ros.common import ParameterSpec, declare, qos_for, qos_profile, spin_node, to_stamp
from train_advisory.ros.msg_json import message_class


@dataclass
class Waiting:
    """The wait for subscribers: since when, and how many topics had one, since when."""

    start: float
    matched: int = 0
    since: float = 0.0


PARAMS = {
    "bag": ParameterSpec("", "rosbag2 folder to play", check=lambda v: None if v else "required"),
    "rate": ParameterSpec(1.0, "bag seconds per wall second", low=0.01, high=1000.0),
    "start_offset_s": ParameterSpec(0.0, "start this far into the bag, s", low=0.0),
    "wait_for_subscribers_s": ParameterSpec(5.0, "wait up to this long (wall s) for subscribers to discover the "
                                                 "player before the first message", low=0.0, high=120.0),
    "publish_clock": ParameterSpec(True, "publish /clock from the bag time"),
    "clock_hz": ParameterSpec(40.0, "how often /clock is published, wall Hz (ros2 bag play's default: 40)",
                              low=1.0, high=1000.0),
    "exit_at_end": ParameterSpec(True, "exit when the bag has been played"),
}


def playback_qos(conn) -> topics.QosSpec:
    """The QoS a bag connection is replayed with: the recorded one, else the topic contract's."""
    spec = recorded_qos(getattr(getattr(conn, "ext", None), "offered_qos_profiles", None))
    if spec is not None:
        return spec
    return topics.BY_NAME[conn.topic].qos if conn.topic in topics.BY_NAME else topics.STREAM_QOS


class BagPlayerNode(Node):
    def __init__(self):
        super().__init__("bag_player")
        self.p = declare(self, PARAMS)
        try:
            self.reader = Reader(self.p["bag"])
            self.reader.open()
        except Exception as exc:  # noqa: BLE001 - rosbags raises several types for a bad folder
            raise InputError(self.p["bag"], None, f"cannot open the bag: {exc}") from exc
        self.pubs = {}
        self.latched = set()
        for conn in self.reader.connections:
            if conn.topic not in self.pubs:
                spec = playback_qos(conn)
                if spec.durability == "transient_local":
                    self.latched.add(conn.topic)
                self.pubs[conn.topic] = self.create_publisher(message_class(conn.msgtype), conn.topic,
                                                              qos_profile(spec))
        self.clock_pub = self.create_publisher(ClockMsg, topics.CLOCK.name, qos_for(topics.CLOCK))
        self.messages = self.reader.messages()
        self.t0_bag = self.reader.start_time + int(self.p["start_offset_s"] * 1e9)
        self.t0_wall = math.inf   # set once subscribers have discovered the player (wait_for_subscribers)
        self.waiting = Waiting(time.monotonic())
        self.finished = False
        self.pending = None
        self.played = 0
        self.next_clock = 0.0
        self.create_timer(0.005, self.play, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(f"playing {self.p['bag']} ({self.reader.message_count} messages) "
                               f"x{self.p['rate']:g}")

    def wait_for_subscribers(self) -> bool:
        """Whether to start playing: DDS discovery takes seconds, and messages on a volatile topic
        published before a subscriber has matched are lost to it. Starts once the number of topics
        with a subscriber has not grown for 0.5 s (at least one), or after ``wait_for_subscribers_s``."""
        now, w = time.monotonic(), self.waiting
        matched = sum(pub.get_subscription_count() > 0 for pub in self.pubs.values())
        if matched > w.matched:
            w.matched, w.since = matched, now
        if (w.matched > 0 and now - w.since >= 0.5) or now - w.start >= self.p["wait_for_subscribers_s"]:
            self.t0_wall = now
            self.get_logger().info(f"{w.matched} of {len(self.pubs)} topics have subscribers: playing")
            return True
        return False

    def play(self):
        if self.t0_wall == math.inf and not self.wait_for_subscribers():
            return
        bag_now = self.t0_bag + int((time.monotonic() - self.t0_wall) * self.p["rate"] * 1e9)
        if bag_now < self.t0_bag:
            return
        now = time.monotonic()
        if self.p["publish_clock"] and now >= self.next_clock:
            # every /clock message wakes the timers of every use_sim_time node: not more than needed
            self.clock_pub.publish(ClockMsg(clock=to_stamp(bag_now * 1e-9)))
            self.next_clock = now + 1.0 / self.p["clock_hz"]
        while True:
            if self.pending is None:
                try:
                    self.pending = next(self.messages)
                except StopIteration:
                    if not self.finished:   # once (the timer keeps running with exit_at_end false)
                        self.finished = True
                        self.get_logger().info(f"played {self.played} messages")
                    if self.p["exit_at_end"]:
                        self.context.try_shutdown()
                    return
            conn, stamp_ns, raw = self.pending
            if stamp_ns < self.t0_bag:
                if conn.topic not in self.latched:
                    self.pending = None
                    continue  # before the start offset; latched topics are still delivered
            elif stamp_ns > bag_now:
                return
            self.pubs[conn.topic].publish(bytes(raw))
            self.played += 1
            self.pending = None

    def destroy_node(self):
        self.reader.close()
        return super().destroy_node()


def main() -> int:
    return spin_node(BagPlayerNode, threads=1)

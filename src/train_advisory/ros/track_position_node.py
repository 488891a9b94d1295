"""The track-position node: publishes ``/train/state`` (and the meter on ``/train/energy``) from a
measured run, as a live train's odometry would.

Where the bag player replays a bag verbatim on bag time (with ``/clock``), this node is a *source
of position*: it reads a measured-run bag through the same checks as calibration (a bad bag is a
clear error naming it, and the node exits with status 2), and by default re-stamps every sample
with the node's clock, keeping the recorded intervals scaled by ``rate``, so a stack on wall time
sees a train running now. The other source of ``/train/state`` is the simulated train node.
"""

from __future__ import annotations

import time

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from train_advisory_msgs.msg import EnergyMeter, TrainState

from train_advisory.errors import InputError
from train_advisory.io.measured_run import read_run
from train_advisory.ros.common import STREAM, TOPIC_ENERGY, TOPIC_STATE, ParameterSpec, declare, spin_node, to_stamp

PARAMS = {
    "bag": ParameterSpec("", "measured-run bag (rosbag2 folder or .mcap file)",
                         check=lambda v: None if v else "required"),
    "rate": ParameterSpec(1.0, "recorded seconds per wall second", low=0.01, high=1000.0),
    "start_offset_s": ParameterSpec(0.0, "start this far into the run, s", low=0.0),
    "restamp": ParameterSpec(True, "stamp samples with this node's clock (false: the recorded stamps)"),
    "publish_energy": ParameterSpec(True, "also publish the energy meter on /train/energy"),
    "exit_at_end": ParameterSpec(True, "exit when the run has been played"),
}


class TrackPositionNode(Node):
    def __init__(self):
        super().__init__("track_position")
        self.p = declare(self, PARAMS)
        self.run = read_run(self.p["bag"])   # BagError (an InputError) names the bag and the problem
        r = self.run
        events = [(t, 0, i) for i, t in enumerate(r.state_t_s) if t >= self.p["start_offset_s"]]
        if self.p["publish_energy"]:
            events += [(t, 1, i) for i, t in enumerate(r.meter_t_s) if t >= self.p["start_offset_s"]]
        self.events = sorted(events)
        if not self.events:
            raise InputError(self.p["bag"], "start_offset_s", f"is past the end of the run ({r.duration_s:.0f} s)")
        self.next = 0
        self.pub_state = self.create_publisher(TrainState, TOPIC_STATE, STREAM)
        self.pub_energy = self.create_publisher(EnergyMeter, TOPIC_ENERGY, STREAM)
        self.t0_run = self.events[0][0]
        self.t0_wall = time.monotonic() + 0.5   # let subscribers discover us first
        self.t0_clock = None
        self.done_at = None
        self.create_timer(0.005, self.play, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(f"track position from {r.bag} (run {r.run_id}, {r.duration_s:.0f} s, "
                               f"{len(r.state_t_s)} states) x{self.p['rate']:g}")

    def stamp(self, t_run: float):
        if not self.p["restamp"]:
            return to_stamp(self.run.start_stamp_ns * 1e-9 + t_run)
        if self.t0_clock is None:
            self.t0_clock = self.get_clock().now().nanoseconds * 1e-9 - (t_run - self.t0_run) / self.p["rate"]
        return to_stamp(self.t0_clock + (t_run - self.t0_run) / self.p["rate"])

    def play(self):
        now_run = self.t0_run + (time.monotonic() - self.t0_wall) * self.p["rate"]
        r = self.run
        while self.next < len(self.events) and self.events[self.next][0] <= now_run:
            t, kind, i = self.events[self.next]
            self.next += 1
            if kind == 0:
                msg = TrainState(position_m=float(r.line.chainage.chainage_m(float(r.position_m[i]))),  # as recorded
                                 speed_mps=float(r.speed_mps[i]))
                msg.header.stamp, msg.header.frame_id = self.stamp(t), "line"
                self.pub_state.publish(msg)
            else:
                msg = EnergyMeter(consumed_j=float(r.consumed_j[i]), regenerated_j=float(r.regenerated_j[i]))
                msg.header.stamp = self.stamp(t)
                self.pub_energy.publish(msg)
        if self.next >= len(self.events) and self.p["exit_at_end"]:
            if self.done_at is None:
                self.done_at = time.monotonic()
                self.get_logger().info(f"run {r.run_id} played")
            elif time.monotonic() - self.done_at > 1.0:   # let the last messages reach the subscribers
                self.context.try_shutdown()


def main() -> int:
    return spin_node(TrackPositionNode, threads=1)

"""The wind node: publishes the forecast projected on the track, latched, from a forecast file or
from the ``/wind/forecast`` of a measured-run bag."""

from __future__ import annotations

from rclpy.node import Node
from train_advisory_msgs.msg import WindProfile

from train_advisory.io.wind_file import load_wind
from train_advisory.model.wind import WindProfile as CoreWind
from train_advisory.ros.common import LATCHED, TOPIC_WIND, ParameterSpec, declare, spin_node, to_stamp

PARAMS = {
    "wind_file": ParameterSpec("", "wind file (YAML/JSON: position_m, along_track_mps); empty = calm"),
    "bag": ParameterSpec("", "measured-run bag whose forecast to publish (instead of wind_file)"),
    "republish_period_s": ParameterSpec(0.0, "republish this often (0 = once; the topic is latched)", low=0.0),
}


class WindNode(Node):
    def __init__(self):
        super().__init__("wind")
        self.p = declare(self, PARAMS)
        if self.p["wind_file"] and self.p["bag"]:
            raise ValueError("parameters wind.wind_file and wind.bag: give one source, not both")
        if self.p["bag"]:
            from train_advisory.io.measured_run import read_run
            self.wind = read_run(self.p["bag"]).wind   # a bad bag: an error naming it, exit 2
        else:
            self.wind = load_wind(self.p["wind_file"]) if self.p["wind_file"] else CoreWind.calm()
        self.pub = self.create_publisher(WindProfile, TOPIC_WIND, LATCHED)
        self.publish()
        if self.p["republish_period_s"] > 0:
            self.create_timer(self.p["republish_period_s"], self.publish)

    def publish(self):
        msg = WindProfile(position_m=self.wind.position_m.tolist(), along_track_mps=self.wind.along_track_mps.tolist())
        msg.header.stamp = to_stamp(self.get_clock().now().nanoseconds * 1e-9)
        msg.header.frame_id = "line"
        self.pub.publish(msg)


def main() -> int:
    return spin_node(WindNode, threads=1)

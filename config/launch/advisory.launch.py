"""ros2 launch file for users with a full ROS 2 Jazzy install (apt). UNTESTED here: the pip
install this project is developed on has no `launch`/`launch_ros`; `train-advisory stack
--config config/stack/demo.yaml` is the tested equivalent.

    ros2 launch config/launch/advisory.launch.py rate:=10.0

The executables are the console scripts of this package (installed into the environment that
runs `ros2 launch`); parameters come from config/nodes.yaml. The node set is config/stack/demo.yaml's
(names, executables, parameter files, which nodes respawn, the simulated train ending the stack):
tests/app/test_deploy_files.py parses this file and checks it against that one.
"""

from pathlib import Path

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

PARAMS = str(Path(__file__).resolve().parents[1] / "nodes.yaml")


def generate_launch_description():
    rate = LaunchConfiguration("rate")
    return LaunchDescription([
        DeclareLaunchArgument("rate", default_value="10.0", description="simulated seconds per wall second"),
        Node(executable="train-advisory-wind", name="wind", parameters=[PARAMS], respawn=True),
        Node(executable="train-advisory-replanner", name="replanner", parameters=[PARAMS], respawn=True,
             respawn_delay=0.5),
        Node(executable="train-advisory-bridge", name="rosbridge", parameters=[PARAMS], respawn=True),
        Node(executable="train-advisory-simulated-train", name="simulated_train",
             parameters=[PARAMS, {"rate": rate}], on_exit=Shutdown()),
    ])

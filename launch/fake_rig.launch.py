"""The suite on the fake rig: ros2 launch softgrip_ros fake_rig.launch.py.

Thin on purpose: the nodes come from softgrip_ros.bringup.launch (tested core code), which
reads the suite description. Options: namespace:=, side:=.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from softgrip_ros.bringup.launch import FAKE_ARGUMENTS, fake_launch_nodes


def _nodes(context):
    namespace = LaunchConfiguration('namespace').perform(context)
    side = LaunchConfiguration('side').perform(context)
    return [Node(**node) for node in fake_launch_nodes(namespace, side)]


def generate_launch_description():
    """Return the launch description: its arguments, then the fake rig and the suite."""
    arguments = [DeclareLaunchArgument(name, default_value=default, description=text)
                 for name, (default, text) in FAKE_ARGUMENTS.items()]
    return LaunchDescription([*arguments, OpaqueFunction(function=_nodes)])

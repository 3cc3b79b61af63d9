"""The suite on the rig's hardware: ros2 launch softgrip_ros rig.launch.py ports:=<file>.

Thin on purpose: the nodes come from softgrip_ros.bringup.launch (tested core code), which
reads the suite description and the ports file. Options: ports:=, namespace:=, side:=.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from softgrip_ros.bringup.launch import RIG_ARGUMENTS, rig_launch_nodes


def _nodes(context):
    ports = LaunchConfiguration('ports').perform(context)
    namespace = LaunchConfiguration('namespace').perform(context)
    side = LaunchConfiguration('side').perform(context)
    return [Node(**node) for node in rig_launch_nodes(ports, namespace, side)]


def generate_launch_description():
    """Return the launch description: its arguments, then the suite's nodes."""
    arguments = [DeclareLaunchArgument(name, description=text) if default is None else
                 DeclareLaunchArgument(name, default_value=default, description=text)
                 for name, (default, text) in RIG_ARGUMENTS.items()]
    return LaunchDescription([*arguments, OpaqueFunction(function=_nodes)])

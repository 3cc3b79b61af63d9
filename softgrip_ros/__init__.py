"""softgrip_ros: a ROS 2 node suite for a soft-fingertip grasping rig.

The subpackages model, devices, control, sim and trials are the pure core and import no rclpy;
nodes is the thin ROS 2 shell over them.
"""

__version__ = '0.1.0'

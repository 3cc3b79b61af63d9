"""The live dashboard's core: what it shows (board), how it is served (server), the page (static/).

No rclpy here: nodes/dashboard.py feeds the board from the suite's topics and implements the
controls over ROS.
"""

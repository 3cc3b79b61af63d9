"""The fake rig: rig physics and device emulators, so every node runs without hardware.

Pure Python, no rclpy: the fake_rig node is the thin shell that runs it.
"""

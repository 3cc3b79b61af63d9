"""Starting the suite: its one description, the ports file, `softgrip up`, the doctor.

Pure Python, no rclpy: what the launch files, the fake-rig suite of trials and tests and the
`softgrip up`, `doctor` and `calibrate-sensors` commands share.
"""

"""Contact and grasp stiffness of soft fingertips (Ma et al., Biomimetics 2023), and the rig.

Pure Python over numpy and scipy: no rclpy import anywhere in this package, so the estimator
node, the fake rig, trials and tests share one implementation.
"""

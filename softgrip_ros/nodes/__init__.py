"""The ROS 2 shell: one thin module per executable (parameters, topics, calls into the core)."""

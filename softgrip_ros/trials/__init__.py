"""Trials: the paper's experiments as runnable protocols (pure Python, no rclpy)."""

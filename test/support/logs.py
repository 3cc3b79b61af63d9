"""A stand-in for an rclpy logger that keeps what the core said, for tests without ROS."""

from __future__ import annotations


class Log:
    """Collects (level, text) pairs; rclpy's keyword arguments (throttling) are ignored."""

    def __init__(self) -> None:
        self.lines: list[tuple[str, str]] = []

    def info(self, text: str, **_: object) -> None:
        """Keep an info line."""
        self.lines.append(('info', text))

    def warning(self, text: str, **_: object) -> None:
        """Keep a warning line."""
        self.lines.append(('warning', text))

    def error(self, text: str, **_: object) -> None:
        """Keep an error line."""
        self.lines.append(('error', text))

"""``ros2 run softgrip_ros trial_runner PROTOCOL [options]``: `softgrip trial run` by ROS's name.

Not a node: the executable hands its arguments to the softgrip command, so the two are one
code path (arguments, output, exit status). The trial's ROS side is :mod:`softgrip_ros.ros_rig`.
"""

from __future__ import annotations

import sys

from softgrip_ros.cli import main as cli_main


def main(args: list[str] | None = None) -> None:
    """Run `softgrip trial run` with ``args`` (default: the command line); exit with its status."""
    # No strip_ros_args here: the cli drops `--ros-args ...` itself, wherever they come.
    raise SystemExit(cli_main(['trial', 'run', *(sys.argv[1:] if args is None else args)]))


if __name__ == '__main__':
    main()

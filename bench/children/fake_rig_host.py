"""The driver side for bench_fake_rig.py: reads every port, commands both motors at 500 Hz.

Runs in its own process, so the fake rig's share of a core is measured with a real host on its
ports and nothing of the host's own work counted in it.
"""

from __future__ import annotations

import sys
import time

from softgrip_ros.devices import protocol
from softgrip_ros.devices.transport import SerialPort

COMMAND_PERIOD = 0.002  # s: a 500 Hz force loop, both motors


def main(argv: list[str]) -> int:
    """Serve the ports in ``argv[0]`` for ``argv[1]`` seconds."""
    run_dir, seconds = argv[0], float(argv[1])
    ports = {name: SerialPort(f'{run_dir}/{name}', 460800, timeout=0.0005)
             for name in ('imu', 'load_cell_grasp', 'load_cell_push', 'motor_grasp',
                          'motor_push')}
    parsers = {name: protocol.BinaryParser() for name in ports}
    frames = 0
    seq = 0
    end = time.monotonic() + seconds
    next_command = time.monotonic()
    while time.monotonic() < end:
        for name, port in ports.items():
            frames += len(parsers[name].feed(port.read(4096)))
        if time.monotonic() >= next_command:
            next_command += COMMAND_PERIOD
            ports['motor_grasp'].write(
                protocol.encode(protocol.MotorCommand(0, True, 0.5, 100), seq, 0))
            ports['motor_push'].write(
                protocol.encode(protocol.MotorCommand(0, True, 0.1, 100), seq, 0))
            seq += 1
    print(frames)
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))

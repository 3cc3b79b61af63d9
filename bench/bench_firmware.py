"""The firmware's worst main-loop pass in each sketch, from simavr, against the period it serves.

Each sketch runs on firmware/sim/softgrip_sim (an ATmega328P at 16 MHz, paced to real time)
under its real load, with the host's end of its serial port read (and, for the motor board,
written) as a driver does:
* imu_bridge: the emulated MPU6050's FIFO at 1 kHz; its period is 1 ms;
* load_cell_board: one HX711 at 80 samples/s; its period is 12.5 ms;
* motor_driver_board: MOTOR_COMMAND at 500 Hz, as a force loop sends them; its period is 2 ms.

Every sketch toggles pin D12 once per pass of loop(), and the harness times the longest gap
between toggles in simulated cycles, so the figure is the AVR's own, whatever the host's load.
The row's baseline is the period: the ratio is the share of it the slowest pass takes.
"""

from __future__ import annotations

from pathlib import Path
import subprocess
import sys
import threading

import common

ROOT = Path(__file__).resolve().parents[1]
FIRMWARE = ROOT / 'firmware'
sys.path.insert(0, str(FIRMWARE / 'sim'))
from simboard import SimulatedBoard  # noqa: E402

from softgrip_ros.devices import protocol  # noqa: E402
from softgrip_ros.devices.transport import SerialPort  # noqa: E402

#: sketch: (harness options, the period its loop serves in us, what the period is)
SKETCHES = {
    'imu_bridge': (('--mpu6050', '0x68', '--mpu-int', '2'), 1000.0, 'the 1 kHz IMU sample'),
    'load_cell_board': (('--hx711', '2,3,5'), 12500.0, 'the 80 Hz HX711 conversion'),
    'motor_driver_board': ((), 2000.0, 'the 500 Hz motor command'),
}
F_CPU = 16_000_000


def _host(path: str, commands: bool, stop: threading.Event) -> threading.Thread:
    """Read the board's frames (and send 500 Hz commands) until ``stop``."""
    def run() -> None:
        port = SerialPort(path, 500000, timeout=0.002)
        seq = 0
        try:
            while not stop.is_set():
                if commands:
                    port.write(protocol.encode(protocol.MotorCommand(0, True, 0.3, 100), seq, 0))
                    seq = (seq + 1) % protocol.SEQ_MODULO
                port.read(4096)
        finally:
            port.close()
    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    return thread


def one_run(sketch: str, seconds: float) -> dict:
    """Run one sketch for ``seconds`` of simulated time; return its loop figures."""
    options, _, _ = SKETCHES[sketch]
    elf = FIRMWARE / 'build' / f'{sketch}-uno' / f'{sketch}.elf'
    board = SimulatedBoard(elf, '--loop-pin', '12', *options)
    stop = threading.Event()
    host = _host(board.pty, sketch == 'motor_driver_board', stop)
    try:
        stop.wait(seconds)
        stats = board.stats()
    finally:
        stop.set()
        host.join(timeout=5)
        board.close()
    return {'worst_cycles': stats['loop_worst_cycles'],
            'worst_us': stats['loop_worst_cycles'] / F_CPU * 1e6,
            'passes': stats['loop_passes'], 'worst_lag_ms': stats['worst_lag_ms']}


def run(runs: int, seconds: float) -> dict:
    """Build the firmware, run every sketch ``runs`` times; return the worst pass of each."""
    subprocess.run(['make', '--no-print-directory', '-C', str(FIRMWARE), 'sketches', 'sim'],
                   check=True, stdout=subprocess.DEVNULL)
    results = {}
    for sketch, (_, period_us, what) in SKETCHES.items():
        rounds = [one_run(sketch, seconds) for _ in range(runs)]
        worst = max(rounds, key=lambda r: r['worst_cycles'])
        results[sketch] = {'period_us': period_us, 'period': what, 'runs': rounds,
                           'worst_cycles': worst['worst_cycles'], 'worst_us': worst['worst_us'],
                           'share_of_period': worst['worst_us'] / period_us}
    return results


def rows(r: dict) -> list:
    """Return the table rows: each sketch's worst pass against its period."""
    from table import Row

    return [Row(21, f'{sketch} worst loop() pass (simavr, {int(v["worst_cycles"])} cycles)',
                'us', v['worst_us'], v['period_us'], v['period'], ('ratio<=', 1.0))
            for sketch, v in r.items()]


def main(argv: list[str] | None = None) -> int:
    """Run the firmware benchmark and print its table; write JSON when asked."""
    parser = common.parser(__doc__.splitlines()[0])
    parser.add_argument('--runs', type=int, default=3, help='runs per sketch (default 3)')
    parser.add_argument('--seconds', type=float, default=5.0,
                        help='simulated seconds per run (default 5)')
    args = parser.parse_args(argv)
    results = run(args.runs, args.seconds)
    print(f'firmware: worst loop() pass over {args.runs} runs of {args.seconds:g} s, simavr')
    print(f'{"sketch":<20} {"cycles":>8} {"us":>9} {"period us":>10} {"share":>7}')
    for sketch, v in results.items():
        print(f'{sketch:<20} {v["worst_cycles"]:8.0f} {v["worst_us"]:9.1f} '
              f'{v["period_us"]:10.0f} {v["share_of_period"]:6.1%}')
    common.write_json(args.json, results)
    return 0


if __name__ == '__main__':
    sys.exit(main())

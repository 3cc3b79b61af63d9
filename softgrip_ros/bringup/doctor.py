"""``softgrip doctor``: what is wrong with this computer and rig, each in one line with its fix.

Each check returns :class:`Finding` lines. A finding is ``ok``, a ``warn`` (a trial can run, but
worse: no real-time priority, an old calibration) or a ``fail`` (it would stop a trial: a
missing port, a silent board, an uncalibrated sensor, another suite in the domain). The
command exits non-zero when any check fails. The device access (pyserial, smbus2, the ROS
graph) is passed in, so that every check runs in the tests against mocked hardware.

The checks, in the order they run:

1. ``clock``: the monotonic clock is monotonic and fine-grained;
2. ``realtime``: this user may give the force loops SCHED_FIFO 40;
3. ``domain``: no suite is already running in this ROS domain;
4. ``ports``: each board's port exists and this user may open it (the dialout group);
5. ``boards``: a board answers on each port with HEARTBEATs of a supported firmware version
   and the data its kind sends (or ASCII lines), and not another board's;
6. ``i2c``: the IMU's bus is readable and WHO_AM_I says MPU6050;
7. ``calibration``: each sensor's calibration file exists, reads, and is recent.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
import os
from pathlib import Path
import threading
import time
from typing import Any, Protocol

from softgrip_ros.bringup.description import FAKE_RIG, discovery_refusal, side_of
from softgrip_ros.bringup.rig_ports import IMU, LOAD_CELLS, RigPorts
from softgrip_ros.control.realtime import use_fifo_priority
from softgrip_ros.devices import protocol
from softgrip_ros.errors import SoftgripError

OK, WARN, FAIL = 'ok', 'warn', 'FAIL'
#: The force loops' priority (config/force_controllers.yaml's loop_priority).
LOOP_PRIORITY = 40
#: An Uno resets when its port is opened, and its bootloader waits about a second before the
#: sketch runs and sends its first HEARTBEAT (10 a second after that).
LISTEN_S = 2.5
BAUD = 500000
#: How a node of the suite appears on a command line: ``python -m softgrip_ros.nodes.<x>``, or
#: ros2 run's console script ``.../lib/softgrip_ros/<x>``.
NODE_MODULES = 'softgrip_ros.nodes.'
EXECUTABLES = frozenset({'fake_rig', 'imu_driver', 'load_cell', 'force_controller',
                         'stiffness_estimator'})
#: A calibration older than this is worth doing again (the cells drift, fingertips change).
STALE_CALIBRATION_DAYS = 30
MPU6050_WHO_AM_I = (0x68,)
#: The data frames each kind of board sends besides HEARTBEATs; a motor board sends none
#: unprompted (its acknowledgements answer commands).
BOARD_DATA = {'imu': protocol.ImuRaw, 'load_cell': protocol.LoadCellRaw, 'motor': None}


@dataclass(frozen=True)
class Finding:
    """One line of the doctor's report: which check, about what, how it went, what to do."""

    check: str
    subject: str
    level: str
    message: str

    def line(self) -> str:
        """Return the finding as the line the command prints."""
        return f'{self.level:<4}  {self.check:<11} {self.subject:<16} {self.message}'


class SerialPort(Protocol):
    """What the board check reads from an open port (pyserial's Serial has it)."""

    def read(self, size: int) -> bytes:
        """Return up to ``size`` bytes, fewer after the port's timeout."""

    def close(self) -> None:
        """Close the port."""


class I2cBus(Protocol):
    """What the I2C check reads (smbus2's SMBus has it)."""

    def read_byte_data(self, address: int, register: int) -> int:
        """Return one register's byte."""

    def close(self) -> None:
        """Close the bus."""


def board_kind(name: str) -> str:
    """Return 'imu', 'load_cell' or 'motor' for a board of the ports file."""
    return 'imu' if name == IMU else 'load_cell' if name in LOAD_CELLS else 'motor'


def check_clock(clock: Callable[[], float] = time.monotonic, samples: int = 2000,
                info: Any = None) -> list[Finding]:
    """Check that the clock the nodes stamp and time their loops with never goes back."""
    info = info or time.get_clock_info('monotonic')
    if not info.monotonic:
        return [Finding('clock', 'monotonic', FAIL, 'this system says its monotonic clock is '
                        'not monotonic: the force loops cannot keep time on it')]
    readings = [clock() for _ in range(samples)]
    backwards = sum(b < a for a, b in zip(readings, readings[1:]))
    if backwards:
        return [Finding('clock', 'monotonic', FAIL, f'went back {backwards} times in {samples} '
                        'readings: stamps and the stale checks would be wrong; check the '
                        'kernel and the virtual machine clock source')]
    if info.resolution > 1e-6:
        return [Finding('clock', 'monotonic', WARN, f'resolution {info.resolution * 1e6:.0f} '
                        'us: coarser than the 1 us the stamps assume')]
    return [Finding('clock', 'monotonic', OK, f'monotonic, resolution {info.resolution * 1e9:g} '
                    'ns')]


def _probe_fifo_in_a_thread(priority: int) -> str:
    """Ask for SCHED_FIFO in a thread of its own (which then ends); return '' or why not."""
    result: list[str] = []
    thread = threading.Thread(target=lambda: result.append(use_fifo_priority(priority)),
                              name='doctor-rtprio')
    thread.start()
    thread.join()
    return result[0]


def check_realtime(probe: Callable[[int], str] = _probe_fifo_in_a_thread) -> list[Finding]:
    """Check that the force loops may run under SCHED_FIFO at their priority."""
    refused = probe(LOOP_PRIORITY)
    if not refused:
        return [Finding('realtime', 'rtprio', OK, f'SCHED_FIFO {LOOP_PRIORITY} permitted for '
                        'the force loops')]
    return [Finding('realtime', 'rtprio', WARN, f'SCHED_FIFO {LOOP_PRIORITY}: {refused}. The '
                    'loops then run at normal priority and other work may delay them into a '
                    'stale trip. Grant it: echo "@realtime - rtprio 50" | sudo tee '
                    '/etc/security/limits.d/softgrip.conf; sudo groupadd -f realtime; sudo '
                    'usermod -aG realtime $USER; log in again')]


def check_domain(running: list[str], domain: str) -> list[Finding]:
    """Check that no suite's nodes already run in this ROS domain (``running``: their names)."""
    suite = [name for name in running if name != FAKE_RIG]
    if suite:
        return [Finding('domain', f'ROS_DOMAIN_ID {domain}', FAIL,
                        f'a suite is already running here ({", ".join(suite)}): two would '
                        'fight over the same topics and boards; stop it (Ctrl-C its softgrip '
                        'up), or give this one another ROS_DOMAIN_ID')]
    note = '; a fake rig runs here' if FAKE_RIG in running else ''
    return [Finding('domain', f'ROS_DOMAIN_ID {domain}', OK, f'no other suite running{note}')]


def local_suite_nodes(domain: str, names: Iterable[str],
                      proc: Path = Path('/proc')) -> list[str]:
    """Return which of the suite's nodes ``names`` run on this machine in ROS domain ``domain``.

    Read from /proc, where a node's process is there at once, whereas discovery can take
    seconds to show a node (much longer for one just restarted): a second suite on this
    machine would fight the first for its boards whether or not discovery has caught up. A
    node is ``python -m softgrip_ros.nodes.<executable>`` or ros2 run's console script, named
    by its ``__node:=`` remapping; its domain is the ``ROS_DOMAIN_ID`` it was started with.
    """
    wanted = set(names)
    found = set()
    for cmdline in proc.glob('[0-9]*/cmdline'):
        try:
            words = [w.decode(errors='replace') for w in cmdline.read_bytes().split(b'\0') if w]
            environ = (cmdline.parent / 'environ').read_bytes().split(b'\0')
        except OSError:
            continue  # gone meanwhile, or not ours to read
        node = _suite_node(words)
        if node not in wanted:
            continue
        theirs = next((e.split(b'=', 1)[1].decode(errors='replace') for e in environ
                       if e.startswith(b'ROS_DOMAIN_ID=')), '')
        if (theirs.strip() or '0') == (domain.strip() or '0'):
            found.add(node)
    return sorted(found)


def _suite_node(words: list[str]) -> str:
    """Return the node a command line runs ('' when it runs none of the suite's)."""
    executable = ''
    for i, word in enumerate(words[:3]):
        if word == '-m' and i + 1 < len(words) and words[i + 1].startswith(NODE_MODULES):
            executable = words[i + 1][len(NODE_MODULES):]
        elif '/softgrip_ros/' in word and Path(word).name in EXECUTABLES:
            executable = Path(word).name
    if not executable:
        return ''
    remapped = [w.split(':=', 1)[1] for w in words if w.startswith('__node:=')]
    return remapped[-1] if remapped else executable


def check_discovery(side: str, environ: Mapping[str, str]) -> list[Finding]:
    """Check, for one side of a split (docs/DEPLOYMENT.md), that discovery leaves this machine."""
    if side == 'all':
        return []
    if reason := discovery_refusal(side, environ):
        return [Finding('discovery', side, FAIL, reason)]
    scope = environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE', '') or 'SUBNET (unset)'
    peers = environ.get('ROS_STATIC_PEERS', '').strip()
    return [Finding('discovery', side, OK, f'range {scope}'
                    + (f', static peers {peers}' if peers else '')
                    + ': the other computer needs the same ROS_DOMAIN_ID')]


def clashing(running: Iterable[str], side: str) -> list[str]:
    """Return the nodes of ``running`` that a suite started on ``side`` would clash with.

    On one side of a split, the other side's nodes are the other half, not a second suite.
    """
    return [name for name in running if side == 'all' or side_of(name) == side]


def check_ports(ports: RigPorts, access: Callable[[str, int], bool] = os.access,
                exists: Callable[[str], bool] = os.path.exists,
                fake: bool = False) -> list[Finding]:
    """Check that every board's port exists and that this user may open it.

    ``fake``: the ports are the fake rig's, and a missing one means it is not running.
    """
    findings = []
    for name, port in ports.serial_ports().items():
        if not exists(port) and fake:
            findings.append(Finding('ports', name, FAIL, f'{port} does not exist: the fake rig '
                                    'is not running (softgrip up --fake, or ros2 run '
                                    'softgrip_ros fake_rig)'))
        elif not exists(port):
            findings.append(Finding('ports', name, FAIL, f'{port} does not exist: plug the '
                                    'board in; with /dev/softgrip/ names, install the udev '
                                    'rules and set its serial number (docs/HARDWARE.md); '
                                    'ls -l /dev/serial/by-id/ lists what is plugged in'))
        elif not access(port, os.R_OK | os.W_OK):
            findings.append(Finding('ports', name, FAIL, f'{port}: this user may not open it: '
                                    'sudo usermod -aG dialout $USER, then log in again'))
        else:
            findings.append(Finding('ports', name, OK, f'{port} can be opened'))
    return findings


def port_holders(port: str, proc: Path = Path('/proc')) -> list[str]:
    """Return 'pid (command)' of each process that has ``port`` open (Linux /proc).

    The drivers do not lock their ports, so the doctor looks before it opens one: opening an
    Uno's port resets the board, and a second reader splits its bytes with the first.
    """
    target = os.path.realpath(port)
    holders = []
    for fds in proc.glob('[0-9]*/fd'):
        try:
            opened = {os.path.realpath(fd) for fd in fds.iterdir()}
            # A pseudo-terminal's own other end (the fake rig, simavr's UART bridge) holds
            # the master and keeps the port itself open: it is the board, not a reader.
            if target in opened and not (target.startswith('/dev/pts/')
                                         and '/dev/ptmx' in opened):
                command = (fds.parent / 'comm').read_text().strip()
                holders.append(f'{fds.parent.name} ({command})')
        except OSError:
            continue  # gone meanwhile, or not ours to read
    return holders


def listen(port: SerialPort, seconds: float, clock: Callable[[], float] = time.monotonic
           ) -> bytes:
    """Return what a port sends for ``seconds``."""
    data = bytearray()
    end = clock() + seconds
    while clock() < end:
        data += port.read(4096)
    return bytes(data)


def judge_board(name: str, data: bytes, protocol_name: str, seconds: float) -> Finding:
    """Return what the bytes a board sent for ``seconds`` say about it."""
    kind = board_kind(name)
    if not data:
        return Finding('boards', name, FAIL, f'sent nothing in {seconds:g} s: is it powered '
                       f'and flashed (make flash SKETCH={_sketch(kind)} PORT=...), and at '
                       f'{BAUD} baud?')
    if protocol_name == 'ascii':
        lines = [line for line in data.split(b'\n')[1:-1] if line.strip()]
        printable = [line for line in lines if all(32 <= b < 127 or b in (9, 13) for b in line)]
        if len(printable) >= 2 and len(printable) >= len(lines) // 2:
            return Finding('boards', name, OK, f'{len(printable)} ASCII lines in {seconds:g} s')
        return Finding('boards', name, FAIL, f'{len(data)} bytes but no ASCII lines: the wrong '
                       'baud, or a board speaking the binary protocol (protocol: binary)')
    parser = protocol.BinaryParser()
    frames = parser.feed(data)
    beats = [f.message for f in frames if isinstance(f.message, protocol.Heartbeat)]
    kinds = {type(f.message) for f in frames}
    if not frames:
        return Finding('boards', name, FAIL, f'{len(data)} bytes but no frame of the protocol: '
                       f'the wrong baud (ours is {BAUD}), not our firmware, or an ASCII '
                       'sketch (protocol: ascii)')
    others = [k for other, k in BOARD_DATA.items() if other != kind and k is not None
              and k in kinds]
    if others:
        what = {protocol.ImuRaw: 'IMU samples', protocol.LoadCellRaw: 'load-cell samples'}
        return Finding('boards', name, FAIL, f'the board on this port sends {what[others[0]]}: '
                       "it is another board's port (swapped cables or udev names?)")
    if not beats:
        return Finding('boards', name, FAIL, 'frames but no HEARTBEAT: firmware older than '
                       'these drivers; flash it again from firmware/ (docs/FIRMWARE.md)')
    version = beats[-1].firmware_version
    if (warning := protocol.firmware_warning(version)) is not None:
        return Finding('boards', name, FAIL, warning)
    expected = BOARD_DATA[kind]
    if expected is not None and expected not in kinds:
        return Finding('boards', name, FAIL, f'HEARTBEATs but no {kind.replace("_", "-")} data '
                       'in that time: the board reports a fault (its sensor wiring?); '
                       "see its ERROR frames in the node's diagnostics (docs/HARDWARE.md)")
    faulted = any(b.state == protocol.Heartbeat.STATE_FAULT for b in beats)
    if faulted:
        return Finding('boards', name, WARN, f'firmware {version}, but its HEARTBEAT says '
                       'fault: check its sensor wiring (docs/HARDWARE.md)')
    return Finding('boards', name, OK, f'firmware {version}, {len(beats)} HEARTBEATs in '
                   f'{seconds:g} s')


def _sketch(kind: str) -> str:
    return {'imu': 'imu_bridge', 'load_cell': 'load_cell_board',
            'motor': 'motor_driver_board'}[kind]


def check_boards(ports: RigPorts, open_port: Callable[[str], SerialPort],
                 seconds: float = LISTEN_S, skip: Iterable[str] = (),
                 holders: Callable[[str], list[str]] = port_holders) -> list[Finding]:
    """Listen to every board at once (each opened port resets its board); judge what it sends.

    A port another process has open is not opened: it is named with that process.
    """
    skipped = set(skip)

    def one(name: str, port: str) -> Finding:
        if busy := holders(port):
            return Finding('boards', name, FAIL, f'{port} is open in {", ".join(busy)}: stop '
                           'it first (a running suite, a serial terminal); two readers split '
                           'the bytes, and an Uno resets when its port opens')
        try:
            link = open_port(port)
        except (OSError, SoftgripError) as exc:
            return Finding('boards', name, FAIL, f'{port}: cannot open: '
                           f'{getattr(exc, "strerror", None) or exc}')
        try:
            data = listen(link, seconds)
        except OSError as exc:
            return Finding('boards', name, FAIL, f'{port}: reading failed: '
                           f'{exc.strerror or exc} (unplugged?)')
        finally:
            link.close()
        return judge_board(name, data, str(ports.boards[name].get('protocol', 'binary')),
                           seconds)
    wanted = [(n, p) for n, p in ports.serial_ports().items() if n not in skipped]
    if not wanted:
        return []
    with ThreadPoolExecutor(max_workers=len(wanted)) as pool:
        return list(pool.map(lambda item: one(*item), wanted))


def check_i2c(ports: RigPorts, open_bus: Callable[[int], I2cBus],
              exists: Callable[[str], bool] = os.path.exists) -> list[Finding]:
    """Check the IMU on the computer's own bus: the device, its permission, WHO_AM_I."""
    imu = ports.boards[IMU]
    if imu['transport'] != 'i2c':
        return []
    bus, address = int(imu['i2c_bus']), int(imu['i2c_address'])
    device = f'/dev/i2c-{bus}'
    if not exists(device):
        return [Finding('i2c', IMU, FAIL, f'{device} does not exist: enable I2C (on a '
                        'Raspberry Pi: sudo raspi-config, Interface Options, I2C) or load '
                        'i2c-dev (sudo modprobe i2c-dev)')]
    try:
        handle = open_bus(bus)
    except PermissionError:
        return [Finding('i2c', IMU, FAIL, f'{device}: this user may not open it: sudo groupadd '
                        '-f i2c; sudo usermod -aG i2c $USER (and the udev rules, '
                        'docs/HARDWARE.md), then log in again')]
    except OSError as exc:
        return [Finding('i2c', IMU, FAIL, f'{device}: cannot open: {exc.strerror or exc}')]
    try:
        who = handle.read_byte_data(address, 0x75)   # WHO_AM_I
    except OSError as exc:
        return [Finding('i2c', IMU, FAIL, f'no answer at 0x{address:02x} on {device} '
                        f'({exc.strerror or exc}): check SDA, SCL, power and AD0 (0x68 low, '
                        f'0x69 high); i2cdetect -y {bus} lists what answers')]
    finally:
        handle.close()
    if who not in MPU6050_WHO_AM_I:
        return [Finding('i2c', IMU, FAIL, f'WHO_AM_I at 0x{address:02x} is 0x{who:02x}, not an '
                        "MPU6050's 0x68: another chip, or a clone (add its value to the "
                        "driver's accept_who_am_i)")]
    return [Finding('i2c', IMU, OK, f'MPU6050 at 0x{address:02x} on {device}')]


def check_calibrations(ports: RigPorts, load: Callable[[str, str], Any],
                       now: float | None = None) -> list[Finding]:
    """Check that each sensor's calibration file exists, reads and is recent.

    ``load(kind, path)`` reads one file ('imu' or 'load_cell') and raises on a bad one.
    """
    findings = []
    now = time.time() if now is None else now
    for name, path in ports.calibration_files().items():
        fix = f'softgrip calibrate-sensors --rig {ports.source}'
        if not path:
            findings.append(Finding('calibration', name, WARN, 'no calibration_file: each start '
                                    "uses the params file's values and a calibration is lost "
                                    'on exit'))
            continue
        if not Path(path).is_file():
            findings.append(Finding('calibration', name, FAIL, f'{path} does not exist: '
                                    f'calibrate first ({fix})'))
            continue
        try:
            calibration = load('imu' if name == IMU else 'load_cell', path)
        except SoftgripError as exc:
            findings.append(Finding('calibration', name, FAIL, f'{exc}; calibrate again ({fix})'))
            continue
        missing = [step for step in ('tared', 'spanned')
                   if name != IMU and not getattr(calibration, step, 'yes')]
        if missing:
            findings.append(Finding('calibration', name, WARN, f'{path} was never '
                                    f'{" or ".join(missing)}: its scale is a guess ({fix})'))
            continue
        age_days = (now - Path(path).stat().st_mtime) / 86400.0
        if age_days > STALE_CALIBRATION_DAYS:
            findings.append(Finding('calibration', name, WARN, f'{path} is {age_days:.0f} days '
                                    f'old: worth doing again ({fix})'))
        else:
            findings.append(Finding('calibration', name, OK, f'{path}, {age_days:.1f} days old'))
    return findings


def report(findings: list[Finding]) -> tuple[str, int]:
    """Return the printed report and the exit status (1 when any check failed)."""
    failed = [f for f in findings if f.level == FAIL]
    warned = [f for f in findings if f.level == WARN]
    lines = [f.line() for f in findings]
    lines.append(f'{len(failed)} problem(s) that would stop a trial, {len(warned)} warning(s)'
                 if failed or warned else 'everything checked is ready for a trial')
    return '\n'.join(lines), 1 if failed else 0

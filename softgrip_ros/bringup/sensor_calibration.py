"""``softgrip calibrate-sensors``: the operator's walk-through of the sensors' calibrations.

Three steps, each prompted and each done by a service the nodes already have:

1. both load cells tared with nothing on them (``~/tare``);
2. a known weight hung on each cell in turn for its span (``~/calibrate_span``, with the
   cell's ``reference_force`` set to that weight first);
3. the cube held still for the IMU's gyro calibration (``/imu_driver/calibrate``).

The force controllers are disabled before anything else: a fingertip pressing on a cell would
spoil the tare, and nobody should hang a weight beside a live motor. Each node saves what it
found to its calibration file. The ROS side is :class:`SensorServices`, which the shell
implements (``softgrip_ros/ros_bringup.py``); this module holds the order, the prompts and
what is printed, with no rclpy.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
import math
import re
from typing import Protocol

from softgrip_ros.errors import ConfigError, SoftgripError

#: Standard gravity, for a weight given in kilograms.
G = 9.80665
CELLS = (('grasp_load_cell', 'grasp'), ('push_load_cell', 'push'))
#: The known weights offered by default: each cell's reference_force in load_cells.yaml.
DEFAULT_WEIGHTS = {'grasp_load_cell': 10.0, 'push_load_cell': 5.0}
_WEIGHT = re.compile(r'^\s*([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*(n|kg|g)?\s*$', re.I)


class SensorServices(Protocol):
    """What the walk-through asks of the running suite."""

    def disable_controllers(self) -> list[str]:
        """Disable both force controllers (motors to zero); raise if one refuses; say what."""

    def tare(self, cell: str) -> tuple[bool, str]:
        """Tare one cell; return the node's success and message."""

    def span(self, cell: str, newtons: float) -> tuple[bool, str]:
        """Set the cell's reference_force to ``newtons`` and calibrate its span."""

    def calibrate_imu(self) -> tuple[bool, str]:
        """Calibrate the IMU's gyro (the cube still)."""

    def hang(self, cell: str, newtons: float) -> bool:
        """On the fake rig, hang a weight on a cell itself; return False on a real rig."""


@dataclass(frozen=True)
class Outcome:
    """One calibration's result, as printed at the end."""

    sensor: str
    step: str
    success: bool
    message: str


def parse_weight(text: str, default: float) -> float:
    """Return newtons from ``10``, ``10 N``, ``1.02 kg`` or ``500 g``; '' gives ``default``."""
    if not text.strip():
        return default
    match = _WEIGHT.match(text)
    if match is None:
        raise ConfigError(f'not a weight: {text.strip()[:40]!r} (give newtons, or add kg or g)')
    value = float(match.group(1))
    unit = (match.group(2) or 'n').lower()
    newtons = value * G if unit == 'kg' else value * G / 1000.0 if unit == 'g' else value
    if not (math.isfinite(newtons) and 0.5 <= newtons <= 200.0):
        raise ConfigError(f'a weight of {newtons:.3g} N is outside 0.5 to 200 N: too small to '
                          'span a cell, or more than it should carry')
    return newtons


def walk_through(services: SensorServices, ask: Callable[[str], str],
                 say: Callable[[str], None], *, attempts: int = 3) -> list[Outcome]:
    """Run the three steps, prompting with ``ask`` and reporting with ``say``.

    A step the node refuses (a cell not steady, the cube moving) is offered again, up to
    ``attempts`` times; the outcomes of every sensor are returned whatever happened.
    """
    say('disabling both force controllers first: their motors go to zero')
    for line in services.disable_controllers():
        say(f'  {line}')
    outcomes: list[Outcome] = []

    def attempt(sensor: str, step: str, action: Callable[[], tuple[bool, str]],
                retry: str) -> None:
        for tries in range(1, attempts + 1):
            success, message = action()
            say(f'  {sensor} {step}: {"done" if success else "refused"}: {message}')
            if success or tries == attempts:
                outcomes.append(Outcome(sensor, step, success, message))
                return
            ask(f'{retry}, then press Enter to try again ({tries} of {attempts} tried) ')

    ask('Step 1 of 3, tare: take everything off both load cells (fingertips clear of the '
        'cube, no weight hung), then press Enter ')
    for cell, _ in CELLS:
        attempt(cell, 'tare', lambda cell=cell: services.tare(cell),
                'keep the cells free and still')

    for cell, short in CELLS:
        default = DEFAULT_WEIGHTS[cell]
        while True:
            answer = ask(f'Step 2 of 3, span of the {short} cell: hang a known weight on it, '
                         f'along its axis; its weight in N, or with kg or g [{default:g} N]: ')
            try:
                newtons = parse_weight(answer, default)
                break
            except ConfigError as exc:
                say(f'  {exc}')
        hung = services.hang(cell, newtons)
        if hung:
            say(f'  the fake rig hangs {newtons:g} N on the {short} cell itself')
        try:
            attempt(cell, 'span', lambda cell=cell, n=newtons: services.span(cell, n),
                    'let the weight hang still')
        finally:
            # Whatever ended the span (an answer, EOF, Ctrl-C), no weight stays hung.
            if hung:
                services.hang(cell, 0.0)
        if hung:
            say(f'  the fake rig takes the weight off the {short} cell')
        else:
            ask(f'take the weight off the {short} cell, then press Enter ')

    ask('Step 3 of 3, gyro: hold the cube still (nothing touching it, nothing running), '
        'then press Enter ')
    attempt('imu_driver', 'gyro', services.calibrate_imu, 'keep the cube still')
    return outcomes


def summary(outcomes: list[Outcome], files: dict[str, str]) -> tuple[str, bool]:
    """Return the closing text and whether every calibration succeeded.

    ``files`` names each sensor's calibration file ('' where it keeps none).
    """
    lines = ['calibrations:']
    for outcome in outcomes:
        where = files.get(outcome.sensor, '')
        kept = f'saved to {where}' if where else 'in use, not saved (no calibration_file)'
        lines.append(f'  {outcome.sensor + " " + outcome.step:<21} '
                     f'{"ok" if outcome.success else "FAILED"}: '
                     f'{outcome.message}' + (f'; {kept}' if outcome.success else ''))
    ok = bool(outcomes) and all(o.success for o in outcomes)
    if not ok:
        lines.append('a calibration failed: the sensor keeps its previous one; fix what its '
                     'message says and run softgrip calibrate-sensors again')
    return '\n'.join(lines), ok


def require_services(missing: list[str]) -> None:
    """Fail in one line when the suite is not up."""
    if missing:
        raise SoftgripError(f'no {missing[0]} service: start the suite first (softgrip up '
                            '--rig PORTS_FILE, or --fake) and run this in a second terminal')

"""What the dashboard shows: its charts, their decimated frames and the rig's state. No rclpy.

The suite's streams run at up to 1 kHz; a browser draws at most its screen's rate and a person
reads far less. So the node hands :class:`Board` each stream's newest value as it takes it,
and :meth:`Board.tick` samples all of them at the dashboard's ``rate`` (25 Hz by default) into
one *frame*: a sequence number, a time and one value per series, ``None`` where a stream has
been silent for longer than ``stale`` (a gap in the plot, not a stale value drawn as live).
The last ``window`` seconds of frames are kept for a page that connects late.

Slow, whole-value state (each node's /diagnostics, the grasp stiffness matrix, the trial's
step, the controllers and the e-stop) is kept apart, with a version that changes whenever any
of it does, so the server sends it only when it changed.
"""

from __future__ import annotations

from collections import deque
from dataclasses import asdict, dataclass
import math
import threading
import time
from typing import Any


@dataclass(frozen=True)
class Series:
    """One line of a chart: its key in each frame, legend label, colour and style."""

    key: str
    label: str
    color: str
    dashed: bool = False


@dataclass(frozen=True)
class Chart:
    """One plot of the page."""

    id: str
    title: str
    unit: str
    series: tuple[Series, ...]


_BLUE, _ORANGE, _GREEN, _RED, _PURPLE, _GREY = (
    '#1f77b4', '#ff7f0e', '#2ca02c', '#d62728', '#9467bd', '#7f7f7f')

#: The page's plots, in page order. The node fills the keys (nodes/dashboard.py).
CHARTS: tuple[Chart, ...] = (
    Chart('grasp', 'Grasp force', 'N', (
        Series('grasp.measured', 'measured', _BLUE),
        Series('grasp.setpoint', 'setpoint', _GREY, dashed=True))),
    Chart('push', 'F1, the external force', 'N', (
        Series('push.measured', 'measured', _ORANGE),
        Series('push.setpoint', 'setpoint', _GREY, dashed=True))),
    Chart('inferred', 'F1: inferred from the turn against applied', 'N', (
        Series('push.measured', 'applied (load cell)', _ORANGE),
        Series('estimator.inferred', 'inferred (model)', _PURPLE, dashed=True))),
    Chart('commands', 'Motor commands', 'N', (
        Series('grasp.command', 'grasp motor', _BLUE),
        Series('push.command', 'push motor', _ORANGE))),
    Chart('imu', 'IMU angles', 'deg', (
        Series('imu.roll', 'roll', _RED),
        Series('imu.pitch', 'pitch', _GREEN),
        Series('imu.yaw', 'yaw', _BLUE))),
    Chart('rotation', 'Turn since the reference: measured against predicted', 'deg', (
        Series('rotation.measured.x', 'x measured', _RED),
        Series('rotation.measured.y', 'y measured', _GREEN),
        Series('rotation.measured.z', 'z measured', _BLUE),
        Series('rotation.predicted.x', 'x predicted', _RED, dashed=True),
        Series('rotation.predicted.y', 'y predicted', _GREEN, dashed=True),
        Series('rotation.predicted.z', 'z predicted', _BLUE, dashed=True))),
)

#: Every series key once, in frame order (a series may appear in more than one chart).
SERIES_KEYS: tuple[str, ...] = tuple(dict.fromkeys(s.key for c in CHARTS for s in c.series))

LEVELS = {0: 'OK', 1: 'WARN', 2: 'ERROR', 3: 'STALE'}

_STEP_TEXT = {
    'trial_start': 'started', 'configure': 'configuring', 'set_grasp': 'grasp to {value:g} N',
    'wait_steady': 'waiting for a steady grasp', 'capture_reference': 'capturing the reference',
    # The runner announces a hold when it ends (with its duration); 'record' starts its window.
    'set_external': 'F1 to {value:g} N, holding', 'hold': 'held F1 = {value:g} N',
    'record': 'recording at F1 = {value:g} N', 'release': 'releasing',
    'attempt_failed': 'attempt failed: {reason}', 'trial_end': 'finished',
    'trial_interrupted': 'interrupted', 'trial_failed': 'failed: {reason}',
    'make_safe_failed': 'make-safe FAILED: {reason}',
}


def describe_event(event: dict[str, Any]) -> str:
    """Return one line for a trial event (``/softgrip/trial/event``) as the page shows it."""
    kind = str(event.get('kind', '?'))
    fields = {'value': event.get('value'), 'reason': event.get('reason', '')}
    text = kind.replace('_', ' ')   # a kind this version does not know: its name, as sent
    if kind in _STEP_TEXT:
        try:
            text = _STEP_TEXT[kind].format(**fields)
        except (TypeError, ValueError):  # a step without its value: the step, no traceback
            pass
    where = event.get('configuration')
    if where:
        text = f'{where}: {text}'
        if event.get('attempt'):
            text += f' (attempt {event["attempt"]})'
    return text


def _finite(value: float) -> float | None:
    # JSON has no NaN or infinity; a non-finite sample is a gap, as a silent stream is.
    return value if math.isfinite(value) else None


def _clean(value: Any) -> Any:
    """Return ``value`` with every non-finite float inside it replaced by None (for JSON)."""
    if isinstance(value, float):
        return _finite(value)
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    return value


@dataclass(frozen=True)
class Frame:
    """The series' values at one instant; ``values`` follows :data:`SERIES_KEYS`."""

    seq: int
    time: float
    values: tuple[float | None, ...]

    def as_json(self) -> list:
        """Return the compact form the page reads: ``[seq, time, values...]``."""
        return [self.seq, round(self.time, 3), *(None if v is None else round(v, 6)
                                                   for v in self.values)]


class Board:
    """The dashboard's data, shared between the node's thread and the server's; thread-safe."""

    def __init__(self, window: float = 30.0, rate: float = 25.0, stale: float = 0.5,
                 clock=time.time) -> None:
        if not (window > 0 and rate > 0 and stale > 0):
            raise ValueError('window, rate and stale must be positive')
        self.rate = rate
        self.stale = stale
        self._clock = clock
        self._index = {key: k for k, key in enumerate(SERIES_KEYS)}
        self._latest: list[tuple[float, float] | None] = [None] * len(SERIES_KEYS)
        self._frames: deque[Frame] = deque(maxlen=max(int(window * rate), 1))
        self._seq = 0
        self._state: dict[str, Any] = {
            'diagnostics': {}, 'stiffness': None, 'trial': None, 'protocol': None,
            'controllers': {}, 'estop': None}
        self._version = 0
        self._closed = False
        self._changed = threading.Condition()

    # Fed by the node ---------------------------------------------------------------------------

    def update(self, values: dict[str, float], received: float | None = None) -> None:
        """Take the newest value of some series (keys from :data:`SERIES_KEYS`)."""
        now = self._clock() if received is None else received
        with self._changed:
            for key, value in values.items():
                self._latest[self._index[key]] = (float(value), now)

    def tick(self, now: float | None = None) -> Frame:
        """Sample every series into a new frame and wake the waiting pages."""
        now = self._clock() if now is None else now
        with self._changed:
            values = tuple(None if entry is None or now - entry[1] > self.stale
                           else _finite(entry[0]) for entry in self._latest)
            self._seq += 1
            frame = Frame(self._seq, now, values)
            self._frames.append(frame)
            self._changed.notify_all()
        return frame

    def set_state(self, key: str, value: Any) -> None:
        """Replace one whole state entry (``stiffness``, ``trial``, ``protocol``, ``estop``)."""
        value = _clean(value)
        with self._changed:
            if key not in self._state or key in ('diagnostics', 'controllers'):
                raise KeyError(f'no state entry {key!r} to replace')
            if self._state[key] != value:
                self._state[key] = value
                self._version += 1

    def set_diagnostic(self, name: str, level: int, message: str, hardware_id: str = '',
                       received: float | None = None) -> None:
        """Record one /diagnostics status, by its name."""
        now = self._clock() if received is None else received
        entry = {'level': LEVELS.get(level, str(level)), 'message': message,
                 'hardware_id': hardware_id, 'received': round(now, 3)}
        with self._changed:
            old = self._state['diagnostics'].get(name)
            self._state['diagnostics'][name] = entry
            # A repeat of the same status changes only its time: the page ages entries itself.
            if old is None or {**old, 'received': 0} != {**entry, 'received': 0}:
                self._version += 1

    def set_controller(self, name: str, **fields: Any) -> None:
        """Merge fields (``state``, ``fault``, ``estop``) into a controller's entry."""
        with self._changed:
            entry = self._state['controllers'].setdefault(name, {})
            merged = {**entry, **_clean(fields)}
            if merged != entry:
                self._state['controllers'][name] = merged
                self._version += 1

    def close(self) -> None:
        """Wake every waiting page for good (the node is going)."""
        with self._changed:
            self._closed = True
            self._changed.notify_all()

    # Read by the server ------------------------------------------------------------------------

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` was called."""
        return self._closed

    def state(self) -> tuple[int, dict[str, Any]]:
        """Return the state's version and a copy of it, with the board's clock time."""
        with self._changed:
            return self._version, self._copy_state()

    def _copy_state(self) -> dict[str, Any]:
        copy = {k: (dict(v) if isinstance(v, dict) else v) for k, v in self._state.items()}
        copy['now'] = round(self._clock(), 3)
        return copy

    def layout(self) -> dict[str, Any]:
        """Return the charts and the frame layout, for a page that is starting."""
        return {'charts': [asdict(c) for c in CHARTS], 'keys': list(SERIES_KEYS),
                'rate': self.rate, 'window': self._frames.maxlen / self.rate}

    def frames_after(self, seq: int) -> list[Frame]:
        """Return the kept frames newer than ``seq``."""
        with self._changed:
            return [f for f in self._frames if f.seq > seq]

    def wait(self, seq: int, version: int, timeout: float
             ) -> tuple[list[Frame], tuple[int, dict[str, Any]] | None]:
        """Wait up to ``timeout`` for frames after ``seq``; return them, and the state.

        The state is None while its version is still ``version``.
        """
        with self._changed:
            self._changed.wait_for(
                lambda: self._closed or (self._frames and self._frames[-1].seq > seq), timeout)
            frames = [f for f in self._frames if f.seq > seq]
            state = (self._version, self._copy_state()) if self._version != version else None
            return frames, state

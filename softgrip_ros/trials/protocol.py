"""Trial protocols: the paper's section 4 experiments as YAML files (config/protocols/).

A protocol names one or more configurations (a fingertip's size and modulus, and a grasp
force) and, for each, the same sequence: set the grasp force, wait until it is steady, capture
the reference pose, step the external force F1 with a hold per step (averaging the end of each
hold), and release. :meth:`Protocol.plan` spells that sequence out as steps a runner executes;
:func:`rig_for` gives the rig description a configuration implies (for the fake rig, whose
fingertips are set in the simulation; on the real rig the runner asks the operator to fit
them). Every mistake in a file is one ConfigError line naming the key.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from pathlib import Path
from typing import Any

import yaml

from softgrip_ros.errors import ConfigError, reads
from softgrip_ros.model.estimator import rig_with_overrides
from softgrip_ros.model.rig import (
    RigDescription,
    YamlReader,
    parse_rig,
    read_yaml_file,
    shown,
)
from softgrip_ros.resources import config_dirs

PROTOCOL_KEYS = {'protocol', 'title', 'configurations', 'steady', 'external_force'}
#: A sweep longer than this is a typo, not an experiment.
MAX_STEPS = 1000


@dataclass(frozen=True)
class Configuration:
    """One setting of the rig: fingertip size and modulus (both fingertips), grasp force."""

    name: str
    diameter: float            # m
    youngs_modulus: float      # Pa
    thickness: float | None    # m; None: the rig file's
    grasp_force: float         # N


@dataclass(frozen=True)
class Steady:
    """When the grasp has settled: within +-tolerance (N) for time (s); give up after timeout."""

    tolerance: float
    time: float
    timeout: float


@dataclass(frozen=True)
class Sweep:
    """F1 steps (N) from ``start`` to ``stop`` by ``step``, each held ``hold`` s.

    The last ``record`` s of each hold are averaged.
    """

    start: float
    stop: float
    step: float
    hold: float
    record: float

    def values(self) -> tuple[float, ...]:
        """Return the F1 of every step, both ends included."""
        count = round((self.stop - self.start) / self.step)
        return tuple(round(self.start + i * self.step, 9) for i in range(count + 1))


@dataclass(frozen=True)
class Step:
    """One thing a runner does.

    ``kind`` is one of: ``configure`` (fit or simulate the configuration's fingertips),
    ``set_grasp`` (value N), ``wait_steady``, ``capture_reference``, ``set_external`` (value
    N), ``hold`` (duration s, recording its last ``record`` s), ``release``.
    """

    kind: str
    configuration: Configuration
    value: float = 0.0
    duration: float = 0.0
    record: float = 0.0


@dataclass(frozen=True)
class Protocol:
    """A validated protocol file; see the module docstring."""

    name: str
    title: str
    configurations: tuple[Configuration, ...]
    steady: Steady
    sweep: Sweep
    source: str

    def plan(self) -> list[Step]:
        """Return every step of the trial, in order."""
        steps: list[Step] = []
        for c in self.configurations:
            steps += [Step('configure', c), Step('set_grasp', c, c.grasp_force),
                      Step('wait_steady', c, duration=self.steady.timeout),
                      Step('capture_reference', c)]
            for f1 in self.sweep.values():
                steps += [Step('set_external', c, f1),
                          Step('hold', c, f1, self.sweep.hold, self.sweep.record)]
            steps.append(Step('release', c))
        return steps

    def duration(self) -> float:
        """Return the time the holds alone take (s): a lower bound on the trial's length."""
        return len(self.configurations) * len(self.sweep.values()) * self.sweep.hold


def parse_protocol(data: Any, source: str = 'protocol') -> Protocol:
    """Validate a protocol already parsed from YAML."""
    r = YamlReader(source)
    top = r.mapping(data, '', PROTOCOL_KEYS)
    name = r.require(top, 'protocol', '')
    if not isinstance(name, str) or not name.strip():
        raise r.fail('protocol', f'must be a non-empty name, got {shown(name)}')
    title = top.get('title', name)
    if not isinstance(title, str):
        raise r.fail('title', f'must be text, got {shown(title)}')
    raw = r.require(top, 'configurations', '')
    if not isinstance(raw, list) or not raw:
        raise r.fail('configurations', 'must be a non-empty list')
    configurations = []
    for index, entry in enumerate(raw):
        path = f'configurations[{index}]'
        c = r.mapping(entry, path, {'name', 'fingertip', 'grasp_force'})
        label = c.get('name', f'configuration{index}')
        if not isinstance(label, str) or not label or label in {x.name for x in configurations}:
            raise r.fail(f'{path}.name', f'must be a unique non-empty name, got {shown(label)}')
        tip = r.mapping(r.require(c, 'fingertip', path), f'{path}.fingertip',
                        {'diameter', 'youngs_modulus', 'thickness'})
        thickness = (None if tip.get('thickness') is None
                     else r.number(tip, 'thickness', f'{path}.fingertip'))
        configurations.append(Configuration(
            label, r.number(tip, 'diameter', f'{path}.fingertip'),
            r.number(tip, 'youngs_modulus', f'{path}.fingertip'), thickness,
            r.number(c, 'grasp_force', path)))
    s = r.mapping(r.require(top, 'steady', ''), 'steady', {'tolerance', 'time', 'timeout'})
    steady = Steady(r.number(s, 'tolerance', 'steady'), r.number(s, 'time', 'steady'),
                    r.number(s, 'timeout', 'steady'))
    if steady.timeout <= steady.time:
        raise r.fail('steady.timeout', f'must be longer than steady.time ({steady.time:g} s)')
    f = r.mapping(r.require(top, 'external_force', ''), 'external_force',
                  {'from', 'to', 'step', 'hold', 'record'})
    sweep = Sweep(r.number(f, 'from', 'external_force', positive=False),
                  r.number(f, 'to', 'external_force', positive=False),
                  r.number(f, 'step', 'external_force'),
                  r.number(f, 'hold', 'external_force'),
                  r.number(f, 'record', 'external_force'))
    if sweep.start < 0.0 or sweep.stop < sweep.start:
        raise r.fail('external_force', f'needs 0 <= from <= to, got from {sweep.start:g}, '
                     f'to {sweep.stop:g}')
    steps = (sweep.stop - sweep.start) / sweep.step
    if steps > MAX_STEPS or not math.isclose(steps, round(steps), abs_tol=1e-6):
        raise r.fail('external_force.step', f'must divide to - from ({sweep.stop - sweep.start:g}'
                     f' N) into at most {MAX_STEPS} equal steps, got {sweep.step:g}')
    if sweep.record > sweep.hold:
        raise r.fail('external_force.record', f'must be at most hold ({sweep.hold:g} s), got '
                     f'{sweep.record:g}')
    return Protocol(name.strip(), title, tuple(configurations), steady, sweep, source)


@reads('protocol')
def load_protocol(path: str | Path) -> Protocol:
    """Read and validate a protocol file; every failure is one ConfigError line."""
    return parse_protocol(read_yaml_file(path, 'protocol'), str(path))


def installed_protocols() -> dict[str, Path]:
    """Return the installed protocols by name (the file name without .yaml)."""
    found: dict[str, Path] = {}
    for directory in reversed(config_dirs()):  # most specific last, so it wins
        for file in sorted((directory / 'protocols').glob('*.yaml')):
            found[file.stem] = file
    return found


def find_protocol(name: str) -> Path:
    """Return a protocol file from a path, a name (``section_4_1``) or a section (``4.1``)."""
    if Path(name).suffix in ('.yaml', '.yml') or '/' in name:
        return Path(name)
    installed = installed_protocols()
    key = f'section_{name.replace(".", "_")}' if name.replace('.', '').isdigit() else name
    if key not in installed:
        choices = ', '.join(sorted(installed)) or 'none installed'
        raise ConfigError(f'no protocol {name!r} (installed: {choices}; or give a file)')
    return installed[key]


def rig_for(configuration: Configuration, rig: RigDescription) -> RigDescription:
    """Return the rig with every fingertip and the grasp force set as ``configuration`` says.

    Validated as a rig file is: a configuration the model cannot take is refused here, before a
    trial starts, with the reason.
    """
    overrides: dict[str, Any] = {}
    for tip in rig.fingertips:
        overrides[f'fingertips.{tip.name}.diameter'] = configuration.diameter
        overrides[f'fingertips.{tip.name}.youngs_modulus'] = configuration.youngs_modulus
        if configuration.thickness is not None:
            overrides[f'fingertips.{tip.name}.thickness'] = configuration.thickness
    adjusted = rig_with_overrides(rig, overrides, f'configuration {configuration.name}',
                                  configuration.grasp_force)
    raw = dict(adjusted.raw)
    raw['grasp_force'] = configuration.grasp_force
    return parse_rig(raw, f'configuration {configuration.name}')


def rig_yaml(rig: RigDescription) -> str:
    """Return a rig description as a rig file's text (for the fake rig's ``rig_file``)."""
    return yaml.safe_dump(dict(rig.raw), sort_keys=False)

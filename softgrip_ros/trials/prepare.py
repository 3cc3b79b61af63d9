"""A trial before the rig: its protocol and rigs read, its output folder made, its metadata.

All that `softgrip trial run` settles before any ROS starts. Bad input (a protocol or rig file,
an output folder already in use) fails here in one line, with no node, bag or signal handler
yet to undo. The ROS side (:mod:`softgrip_ros.ros_rig`) takes it from here.
"""

from __future__ import annotations

from dataclasses import dataclass
import datetime
import json
from pathlib import Path
import shutil
import subprocess
from typing import Any

from softgrip_ros import __version__
from softgrip_ros.errors import ConfigError, SoftgripError
from softgrip_ros.model.rig import load_rig
from softgrip_ros.resources import config_file
from softgrip_ros.trials.protocol import Protocol, find_protocol, load_protocol, rig_for, rig_yaml


def git_revision() -> str:
    """Return the source tree's git revision (with '-dirty'), or 'unknown' if not from git."""
    source = Path(__file__).resolve().parents[2]
    try:
        out = subprocess.run(['git', '-C', str(source), 'describe', '--always', '--dirty',
                              '--abbrev=40'], capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return 'unknown'
    return out.stdout.strip() if out.returncode == 0 and out.stdout.strip() else 'unknown'


def default_output(protocol: Protocol, root: Path = Path('trials')) -> Path:
    """Return trials/<UTC time>-<protocol>/, the default output folder."""
    now = datetime.datetime.now(datetime.timezone.utc).strftime('%Y%m%dT%H%M%SZ')
    return root / f'{now}-{protocol.name}'


@dataclass(frozen=True)
class PreparedTrial:
    """A trial ready for the rig: what to run, where it is written, what the bag records."""

    protocol: Protocol
    #: Each configuration's rig file text, by configuration name.
    rig_texts: dict[str, str]
    #: The output folder, made and holding a copy of the protocol file.
    out: Path
    #: What the trial records about itself (the latched metadata topic and the bag's header).
    metadata: dict[str, Any]

    def bag_custom_data(self) -> dict[str, str]:
        """Return the metadata as the bag's custom data: ``softgrip.<key>``, strings or JSON."""
        return {f'softgrip.{k}': v if isinstance(v, str) else json.dumps(v)
                for k, v in self.metadata.items()}

#: A topic with this in its name is the fake rig's ground truth (in a namespace or not).
FAKE_POSE_PART = '/fake_rig/'


def prepare_trial(protocol_name: str, *, fake: bool, out: Path | None, rig_file: str | None,
                  fake_stiffness_scale: float = 1.0,
                  pose_topic: str = '/fake_rig/truth/pose') -> PreparedTrial:
    """Read the protocol and the rig, make the output folder and gather the trial's metadata.

    ``out`` None means :func:`default_output`. Raises ConfigError for bad input (an output
    folder that exists and is not empty included) and SoftgripError when the folder cannot be
    made or written.
    """
    protocol_path = find_protocol(protocol_name)
    protocol = load_protocol(protocol_path)
    base = load_rig(rig_file or str(config_file('rig.yaml')))
    rig_texts = {c.name: rig_yaml(rig_for(c, base)) for c in protocol.configurations}
    out = out if out is not None else default_output(protocol)
    try:
        if out.exists() and (not out.is_dir() or any(out.iterdir())):
            raise ConfigError(f'{out} exists and is not an empty folder: choose another --out')
        out.mkdir(parents=True, exist_ok=True)
        shutil.copy(protocol_path, out / 'protocol.yaml')
        protocol_text = Path(protocol_path).read_text()
    except OSError as exc:
        raise SoftgripError(f'cannot use {out} for the trial: {exc.strerror}') from None
    metadata = {
        'protocol': protocol.name,
        'protocol_file': str(protocol_path),
        'protocol_yaml': protocol_text,
        'rig_file': str(rig_file or config_file('rig.yaml')),
        'rigs': rig_texts,
        # The fake rig's ground truth as the measured pose means a simulation, whoever
        # started the suite (`trial run --fake`, or `softgrip up --fake` beforehand).
        'mode': 'fake' if fake or FAKE_POSE_PART in pose_topic else 'rig',
        'suite': 'started by the trial' if fake else 'already running',
        'fake_stiffness_scale': str(fake_stiffness_scale) if fake else 'n/a',
        'pose_topic': pose_topic,
        'package_version': __version__,
        'git_revision': git_revision(),
        'started': datetime.datetime.now(datetime.timezone.utc).isoformat(),
    }
    return PreparedTrial(protocol, rig_texts, out, metadata)

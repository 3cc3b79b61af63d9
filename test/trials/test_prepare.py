"""A trial before the rig: the output folder, the protocol copy and the metadata, without ROS."""

from __future__ import annotations

import json
from pathlib import Path
import re

import pytest

from softgrip_ros.errors import ConfigError
from softgrip_ros.resources import config_file
from softgrip_ros.trials import prepare
from softgrip_ros.trials.prepare import default_output, prepare_trial
from softgrip_ros.trials.protocol import find_protocol, load_protocol


@pytest.fixture(autouse=True)
def no_git(monkeypatch):
    # git_revision starts git: a unit test must not start a process (test/conftest.py).
    monkeypatch.setattr(prepare, 'git_revision', lambda: 'abc123')


def test_a_fake_trial_is_prepared_with_its_metadata(tmp_path):
    out = tmp_path / 'trial'
    trial = prepare_trial('4.1', fake=True, out=out, rig_file=None, fake_stiffness_scale=1.5)
    protocol_file = find_protocol('4.1')
    assert trial.out == out and trial.protocol.name == 'section_4_1'
    assert (out / 'protocol.yaml').read_text() == protocol_file.read_text()
    assert set(trial.rig_texts) == {c.name for c in trial.protocol.configurations}
    # The bag's header lists the keys in this order; the report and the dashboard read them.
    assert list(trial.metadata) == [
        'protocol', 'protocol_file', 'protocol_yaml', 'rig_file', 'rigs', 'mode', 'suite',
        'fake_stiffness_scale', 'pose_topic', 'package_version', 'git_revision', 'started']
    assert trial.metadata['rig_file'] == str(config_file('rig.yaml'))
    assert trial.metadata['mode'] == 'fake' and trial.metadata['fake_stiffness_scale'] == '1.5'
    assert trial.metadata['git_revision'] == 'abc123'
    custom = trial.bag_custom_data()
    assert custom['softgrip.protocol'] == 'section_4_1'
    assert json.loads(custom['softgrip.rigs']) == trial.rig_texts
    assert all(isinstance(v, str) for v in custom.values())


def test_on_the_real_rig_the_scale_is_not_recorded(tmp_path):
    trial = prepare_trial('4.1', fake=False, out=tmp_path / 'trial', rig_file=None,
                          pose_topic='/camera/cube_pose')
    assert trial.metadata['mode'] == 'rig' and trial.metadata['fake_stiffness_scale'] == 'n/a'
    assert trial.metadata['suite'] == 'already running'


def test_a_running_fake_suite_is_recorded_as_a_simulation(tmp_path):
    # `softgrip up --fake`, then `trial run` without --fake: the pose is the fake rig's truth.
    trial = prepare_trial('4.1', fake=False, out=tmp_path / 'trial', rig_file=None)
    assert trial.metadata['mode'] == 'fake' and trial.metadata['suite'] == 'already running'


@pytest.mark.parametrize('taken', ['a file', 'a folder with a file'])
def test_an_output_in_use_is_refused_before_anything_is_written(tmp_path, taken):
    out = tmp_path / 'out'
    if taken == 'a file':
        out.write_text('')
    else:
        out.mkdir()
        (out / 'earlier').write_text('')
    with pytest.raises(ConfigError, match='exists and is not an empty folder'):
        prepare_trial('4.1', fake=True, out=out, rig_file=None)
    if out.is_dir():
        assert not (out / 'protocol.yaml').exists()


def test_the_default_output_is_named_by_utc_time_and_protocol():
    protocol = load_protocol(find_protocol('4.2'))
    path = default_output(protocol, Path('somewhere'))
    assert path.parent == Path('somewhere')
    assert re.fullmatch(rf'\d{{8}}T\d{{6}}Z-{protocol.name}', path.name)

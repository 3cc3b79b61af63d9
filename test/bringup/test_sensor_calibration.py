"""The sensor walk-through: its order, its prompts, retries and what it reports."""

from __future__ import annotations

import pytest

from softgrip_ros.bringup.sensor_calibration import (
    G,
    parse_weight,
    require_services,
    summary,
    walk_through,
)
from softgrip_ros.errors import ConfigError, SoftgripError


class Services:
    """Records every call; a step can be made to refuse a number of times."""

    def __init__(self, refuse: dict[str, int] | None = None, fake: bool = False) -> None:
        self.calls: list[tuple] = []
        self.refuse = dict(refuse or {})
        self.fake = fake

    def _answer(self, key: str, message: str) -> tuple[bool, str]:
        if self.refuse.get(key, 0) > 0:
            self.refuse[key] -= 1
            return False, f'{key}: not steady'
        return True, message

    def disable_controllers(self) -> list[str]:
        self.calls.append(('disable',))
        return ['grasp_force_controller disabled: disabled: command zero']

    def tare(self, cell):
        self.calls.append(('tare', cell))
        return self._answer(f'tare {cell}', 'offset 1 counts')

    def span(self, cell, newtons):
        self.calls.append(('span', cell, newtons))
        return self._answer(f'span {cell}', f'scale 2 counts/N from {newtons:g} N')

    def calibrate_imu(self):
        self.calls.append(('imu',))
        return self._answer('imu', 'gyro bias [0, 0, 0] rad/s')

    def hang(self, cell, newtons):
        if self.fake:
            self.calls.append(('hang', cell, newtons))
        return self.fake


def scripted(*answers: str):
    prompts: list[str] = []
    queue = list(answers)

    def ask(prompt: str) -> str:
        prompts.append(prompt)
        return queue.pop(0) if queue else '\n'
    return ask, prompts


def test_the_controllers_go_first_then_tare_span_and_gyro_in_order():
    services = Services()
    ask, prompts = scripted('\n', '12\n', '\n', '1 kg\n', '\n', '\n')
    said: list[str] = []
    outcomes = walk_through(services, ask, said.append)
    assert services.calls == [
        ('disable',), ('tare', 'grasp_load_cell'), ('tare', 'push_load_cell'),
        ('span', 'grasp_load_cell', 12.0), ('span', 'push_load_cell', pytest.approx(G)),
        ('imu',)]
    assert prompts[0].startswith('Step 1 of 3') and prompts[-1].startswith('Step 3 of 3')
    assert sum('take the weight off' in p for p in prompts) == 2
    assert [(o.sensor, o.step, o.success) for o in outcomes] == [
        ('grasp_load_cell', 'tare', True), ('push_load_cell', 'tare', True),
        ('grasp_load_cell', 'span', True), ('push_load_cell', 'span', True),
        ('imu_driver', 'gyro', True)]


def test_on_the_fake_rig_the_weights_are_hung_and_taken_off_for_the_operator():
    services = Services(fake=True)
    ask, prompts = scripted()
    walk_through(services, ask, lambda _line: None)
    assert ('hang', 'grasp_load_cell', 10.0) in services.calls
    assert services.calls.index(('hang', 'grasp_load_cell', 10.0)) < services.calls.index(
        ('span', 'grasp_load_cell', 10.0)) < services.calls.index(
        ('hang', 'grasp_load_cell', 0.0))
    assert not any('take the weight off' in p for p in prompts)


def test_a_weight_hung_by_the_fake_rig_is_taken_off_whatever_ends_the_span():
    services = Services(fake=True)

    def interrupted(cell, newtons):
        services.calls.append(('span', cell, newtons))
        raise KeyboardInterrupt
    services.span = interrupted
    ask, _ = scripted()
    with pytest.raises(KeyboardInterrupt):
        walk_through(services, ask, lambda _line: None)
    assert services.calls[-2:] == [('span', 'grasp_load_cell', 10.0),
                                   ('hang', 'grasp_load_cell', 0.0)]


def test_a_refused_step_is_offered_again_and_a_failure_is_reported():
    services = Services(refuse={'imu': 5, 'tare grasp_load_cell': 1})
    ask, prompts = scripted()
    outcomes = walk_through(services, ask, lambda _line: None, attempts=3)
    assert services.calls.count(('tare', 'grasp_load_cell')) == 2
    assert services.calls.count(('imu',)) == 3
    text, ok = summary(outcomes, {'imu_driver': '/cal/imu.yaml',
                                  'grasp_load_cell': '/cal/g.yaml'})
    assert not ok
    assert 'imu_driver gyro' in text and 'FAILED: imu: not steady' in text
    assert 'grasp_load_cell tare  ok: offset 1 counts; saved to /cal/g.yaml' in text
    assert 'not saved (no calibration_file)' in text     # the push cell keeps no file
    assert 'keeps its previous one' in text


def test_a_bad_weight_is_asked_again():
    services = Services()
    ask, prompts = scripted('\n', 'ten\n', '0.1\n', '250 g\n')
    said: list[str] = []
    walk_through(services, ask, said.append)
    assert ('span', 'grasp_load_cell', pytest.approx(0.25 * G)) in services.calls
    assert any("not a weight: 'ten'" in line for line in said)
    assert any('outside 0.5 to 200 N' in line for line in said)


@pytest.mark.parametrize('text, newtons', [('', 7.0), ('5', 5.0), ('5 N', 5.0),
                                            ('2kg', 2 * G), ('500 g', 0.5 * G),
                                            ('1e1', 10.0)])
def test_weights_in_newtons_kilograms_or_grams(text, newtons):
    assert parse_weight(text, 7.0) == pytest.approx(newtons)


@pytest.mark.parametrize('text', ['-5', 'nan', '5 lb', '1e9'])
def test_what_is_not_a_usable_weight_is_one_line(text):
    with pytest.raises(ConfigError):
        parse_weight(text, 7.0)


def test_without_the_suite_the_walk_through_says_what_to_start():
    with pytest.raises(SoftgripError, match='start the suite first'):
        require_services(['/grasp_load_cell/tare'])
    require_services([])

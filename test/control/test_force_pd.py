"""The force loop's core without ROS: the PD law, and every safety promise of the loop."""

from __future__ import annotations

import math

from hypothesis import given, settings
from hypothesis import strategies as st
import pytest

from softgrip_ros.control.force_pd import (
    ForceLoop,
    LoopState,
    PdLaw,
    PdSettings,
    SafetySettings,
)
from softgrip_ros.errors import ConfigError

T = 0.002  # s: the loop's period at 500 Hz


def running_loop(**pd) -> ForceLoop:
    loop = ForceLoop(PdLaw(PdSettings(**pd)), SafetySettings(stale_timeout=0.05, max_force=50.0))
    assert loop.enable()[0]
    return loop


def test_a_setpoint_step_ramps_and_gives_no_derivative_kick():
    law = PdLaw(PdSettings(kp=0.5, kd=0.05, setpoint_rate=100.0, slew_rate=1e6))
    law.step(0.0, 0.0, 1.0, 1.0)
    terms = law.step(30.0, 0.0, 1.002, 1.002)
    # The ramp lets 100 N/s * 2 ms through; the measurement did not move: no D term.
    assert terms.setpoint == pytest.approx(0.2)
    assert terms.d == 0.0
    assert terms.output == pytest.approx(0.2 + 0.5 * 0.2)


def test_the_derivative_uses_sample_times_and_ignores_repeated_samples():
    law = PdLaw(PdSettings(kp=0.0, kd=1.0, feed_forward=0.0, derivative_cutoff=1e4,
                           slew_rate=1e7, min_output=-1e4, max_output=1e4))
    law.step(0.0, 0.0, 1.0, 1.0)
    first = law.step(0.0, 1.0, 1.0125, 1.013)   # 1 N in one 80 Hz sample period: 80 N/s
    assert first.d == pytest.approx(-80.0, rel=1e-3)
    again = law.step(0.0, 1.0, 1.0125, 1.015)   # the same sample, read again by the loop
    assert again.d == first.d


def test_the_integral_does_not_wind_up_while_saturated():
    law = PdLaw(PdSettings(kp=0.0, ki=10.0, feed_forward=0.0, max_output=5.0,
                           setpoint_rate=1e6, slew_rate=1e6))
    now = 1.0
    for _ in range(1000):  # 2 s of a 30 N error the 5 N output can never close
        now += T
        terms = law.step(30.0, 0.0, now, now)
    assert terms.output == 5.0
    assert terms.i <= 5.0 + 10.0 * 30.0 * T  # stopped integrating at the limit


def test_output_limits_and_slew_hold():
    law = PdLaw(PdSettings(kp=10.0, max_output=20.0, min_output=-5.0, slew_rate=1000.0,
                           setpoint_rate=1e6))
    law.step(0.0, 0.0, 1.0, 1.0)
    out = [law.step(40.0, 0.0, 1.0 + k * T, 1.0 + k * T).output for k in range(1, 30)]
    assert max(out) == 20.0
    steps = [b - a for a, b in zip([0.0] + out, out)]
    assert max(steps) <= 1000.0 * T + 1e-12


@pytest.mark.parametrize('sample, now, reason', [
    (None, 1.0, 'no force sample'),
    ((0.0, 10.0), 1.0, 'stamped zero'),
    ((1.5, 10.0), 1.0, 'in the future'),
    ((0.90, 10.0), 1.0, 'stale'),
    ((1.0, math.nan), 1.0, 'non-finite force'),
    ((1.0, math.inf), 1.0, 'non-finite force'),
    ((1.0, 51.0), 1.0, 'beyond max_force'),
])
def test_bad_force_data_zeroes_the_command_at_once_and_latches(sample, now, reason):
    loop = running_loop()
    for k in range(5, 0, -1):  # running, the command off zero
        last = loop.step(10.0, (now - k * T, 5.0), now - k * T)
    assert last.command != 0.0 and last.state is LoopState.RUNNING
    out = loop.step(10.0, sample, now)
    assert out.command == 0.0 and out.state is LoopState.FAULT and reason in out.fault
    # Latched: good data again does not restart it.
    assert loop.step(10.0, (now + 0.001, 5.0), now + 0.002).command == 0.0


@pytest.mark.parametrize('setpoint', [math.nan, math.inf, -math.inf])
def test_a_non_finite_setpoint_trips(setpoint):
    loop = running_loop()
    out = loop.step(setpoint, (1.0, 5.0), 1.0)
    assert out.command == 0.0 and 'non-finite setpoint' in out.fault


def test_the_e_stop_trips_and_blocks_enabling_until_released():
    loop = running_loop()
    loop.step(10.0, (1.0, 5.0), 1.0)
    loop.set_estop(True)
    assert loop.step(10.0, (1.002, 5.0), 1.002).command == 0.0 and loop.fault == 'e-stop'
    assert loop.enable() == (False, 'the e-stop is set: release it first')
    loop.set_estop(False)
    assert loop.step(10.0, (1.004, 5.0), 1.004).command == 0.0  # still latched
    assert loop.enable()[0]


def test_after_a_fault_the_command_ramps_from_zero_never_jumps_back():
    loop = running_loop(setpoint_rate=200.0, slew_rate=2000.0)
    now = 1.0
    for _ in range(500):  # a second at 30 N
        now += T
        out = loop.step(30.0, (now, 30.0), now)
    assert out.command > 25.0
    loop.step(30.0, (now - 1.0, 30.0), now + T)  # stale: trip
    assert loop.enable()[0]
    commands = []
    for _ in range(5):
        now += T
        commands.append(loop.step(30.0, (now, 0.0), now).command)
    # 200 N/s of setpoint ramp from zero: a few newtons at most after 10 ms, not 30.
    assert commands[0] <= 2000.0 * T
    assert max(commands) < 5.0


@pytest.mark.parametrize('field', ['kp', 'kd', 'ki', 'derivative_cutoff', 'slew_rate'])
def test_non_finite_or_negative_settings_are_refused(field):
    with pytest.raises(ConfigError, match=field):
        PdSettings(**{field: math.nan})
    with pytest.raises(ConfigError, match=field):
        PdSettings(**{field: -1.0})


floats = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                   st.floats(-100.0, 100.0))
steps = st.lists(st.tuples(floats, floats, st.floats(-0.1, 0.1), st.floats(0.0, 0.01),
                           st.booleans()), min_size=1, max_size=200)


@settings(max_examples=300)
@given(steps, st.floats(0.0, 20.0), st.floats(0.0, 1.0), st.floats(0.0, 50.0))
def test_whatever_comes_in_the_command_is_finite_and_within_its_limits(seq, kp, kd, ki):
    s = PdSettings(kp=kp, kd=kd, ki=ki, min_output=-10.0, max_output=40.0, slew_rate=3000.0)
    loop = ForceLoop(PdLaw(s), SafetySettings(stale_timeout=0.05, max_force=50.0))
    loop.enable()
    now, last = 100.0, 0.0
    for setpoint, measured, stamp_offset, dt, re_enable in seq:
        now += dt
        if re_enable and loop.state is LoopState.FAULT:
            loop.enable()
        out = loop.step(setpoint, (now + stamp_offset, measured), now)
        assert math.isfinite(out.command)
        assert s.min_output <= out.command <= s.max_output
        if out.state is not LoopState.RUNNING:
            assert out.command == 0.0
        elif out.command != 0.0:
            # Slewed: never a jump, except down to zero on a fault (the safe direction).
            assert abs(out.command - last) <= s.slew_rate * dt + 1e-9 or last == 0.0 and abs(
                out.command) <= s.slew_rate * dt + 1e-9
        last = out.command


def test_limits_narrowed_while_running_hold_at_once():
    law = PdLaw(PdSettings(kp=0.0, max_output=45.0, slew_rate=2000.0, setpoint_rate=1e6))
    now = 1.0
    for _ in range(200):
        now += T
        law.step(45.0, 45.0, now, now)
    assert law.output == 45.0
    law.settings = PdSettings(kp=0.0, max_output=5.0, slew_rate=1e-3, setpoint_rate=1e6)
    now += T
    # Not at the (now tiny) slew rate: the new limit holds on the very next step.
    assert law.step(45.0, 45.0, now, now).output == 5.0


# One spec for the node and the core (control/force_pd.py PD_PARAMETERS, SAFETY_PARAMETERS) ---

def shipped_grasp_controller() -> dict:
    import yaml

    from softgrip_ros.resources import config_file
    raw = yaml.safe_load(config_file('force_controllers.yaml').read_text())
    return raw['/**/grasp_force_controller']['ros__parameters']


def test_the_settings_defaults_are_the_specs_and_what_the_node_ships():
    from softgrip_ros.control.force_pd import PD_PARAMETERS, SAFETY_PARAMETERS

    shipped = shipped_grasp_controller()
    for made, spec in ((PdSettings(), PD_PARAMETERS), (SafetySettings(), SAFETY_PARAMETERS)):
        for param in spec:
            assert getattr(made, param.name) == param.default
    # The grasp controller's params file holds the node's defaults, all but stale_timeout:
    # 0.1 s there, for the whole suite on two cores (docs/FORCE_CONTROL.md), 0.05 s in the code.
    for param in (*PD_PARAMETERS, *SAFETY_PARAMETERS):
        if param.name != 'stale_timeout':
            assert shipped[param.name] == param.default, param.name
    assert (shipped['stale_timeout'], SafetySettings().stale_timeout) == (0.1, 0.05)


def test_the_settings_accept_exactly_the_specs_ranges():
    from softgrip_ros.control.force_pd import PD_PARAMETERS, SAFETY_PARAMETERS

    for cls, spec in ((PdSettings, PD_PARAMETERS), (SafetySettings, SAFETY_PARAMETERS)):
        for param in spec:
            cls(**{param.name: param.low})
            cls(**{param.name: param.high})
            for beyond in (param.low - 1.0, param.high + 1.0, math.nan, math.inf):
                with pytest.raises(ConfigError, match=param.name):
                    cls(**{param.name: beyond})
            with pytest.raises(ConfigError, match=f'{param.name} must be a number'):
                cls(**{param.name: True})

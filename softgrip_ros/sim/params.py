"""The fake rig's sections of rig.yaml (motors, fake_rig), validated like the model's."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from softgrip_ros.model.rig import RigDescription, YamlReader
from softgrip_ros.sim.physics import MotorParams, PhysicsParams

MOTOR_KEYS = {'max_force', 'command_timeout', 'moving_mass', 'viscous_friction',
              'electrical_time_constant'}
FAKE_RIG_KEYS = {'physics_rate', 'contact_offsets', 'contact_damping_ratio', 'contact_rings',
                 'contact_sectors', 'pusher_stiffness', 'seed'}


def _motor(r: YamlReader, motors: Mapping[str, Any], name: str) -> MotorParams:
    path = f'motors.{name}'
    table = r.mapping(r.require(motors, name, 'motors'), path, MOTOR_KEYS)
    return MotorParams(
        max_force=r.number(table, 'max_force', path),
        moving_mass=r.number(table, 'moving_mass', path),
        viscous_friction=r.number(table, 'viscous_friction', path, positive=False),
        electrical_time_constant=r.number(table, 'electrical_time_constant', path),
    )


def physics_params(rig: RigDescription, source: str = 'rig.yaml') -> PhysicsParams:
    """Return the physics parameters from a loaded rig description's raw sections."""
    r = YamlReader(source)
    motors = r.mapping(r.require(rig.raw, 'motors', ''), 'motors', {'grasp', 'push'})
    sim = r.mapping(rig.raw.get('fake_rig', {}), 'fake_rig', FAKE_RIG_KEYS)
    offsets_raw = sim.get('contact_offsets', [[0.0, 0.0]] * len(rig.fingertips))
    if (not isinstance(offsets_raw, list) or len(offsets_raw) != len(rig.fingertips)
            or not all(isinstance(o, list) and len(o) == 2 for o in offsets_raw)):
        raise r.fail('fake_rig.contact_offsets',
                     f'must be one [x, y] pair per fingertip, got {offsets_raw!r}')
    offsets = []
    for i, pair in enumerate(offsets_raw):
        values = {'x': pair[0], 'y': pair[1]}
        offsets.append(tuple(r.number(values, axis, f'fake_rig.contact_offsets[{i}]',
                                      positive=False) for axis in ('x', 'y')))
    damping = r.number(sim, 'contact_damping_ratio', 'fake_rig', positive=False, default=0.15)
    if not 0.0 <= damping <= 2.0:
        raise r.fail('fake_rig.contact_damping_ratio', f'must be in [0, 2], got {damping}')
    rate = r.number(sim, 'physics_rate', 'fake_rig', default=1000.0)
    if not 200.0 <= rate <= 20000.0:
        raise r.fail('fake_rig.physics_rate', f'must be in [200, 20000] Hz, got {rate}')
    return PhysicsParams(
        grasp_motor=_motor(r, motors, 'grasp'),
        push_motor=_motor(r, motors, 'push'),
        contact_offsets=tuple(offsets),
        damping_ratio=damping,
        rings=r.integer(sim, 'contact_rings', 'fake_rig', 2) if 'contact_rings' in sim else 6,
        sectors=(r.integer(sim, 'contact_sectors', 'fake_rig', 4)
                 if 'contact_sectors' in sim else 12),
        pusher_stiffness=r.number(sim, 'pusher_stiffness', 'fake_rig', default=2.0e4),
        rate_hz=rate,
    )

"""Rig physics for the fake rig: the cube, two soft contacts, the pusher and two linear motors.

Deliberately a higher-fidelity plant than the estimator's stiffness model, so that agreement
between them means something (docs/FAKE_RIG.md lists the differences):

* Each fingertip contact is a nonlinear bed of points on a polar grid under the fingertip.
  A point's overlap is ``h = delta - (normal displacement of the face there) - rho^2 / R`` and
  its pressure ``p = k sqrt(h)`` with ``k = 2 E* / (pi sqrt(R))``: for a flat face this is
  exactly Hertz's elliptical pressure, total force ``(4/3) E* sqrt(R) delta^(3/2)`` and contact
  radius ``sqrt(R delta)``, and a tilted face gets the moment that follows from it. The
  tangential stiffness (Mindlin's ``8 G* a`` at the current contact radius) is shared among the
  points in contact with Hertz-pressure weights, and its springs stick where the contact was
  made. The model instead uses equal springs on m x n circles.
* Each contact sits a small configured offset away from its face centre (the paper blames such
  offsets for part of its measured-minus-theory gaps).
* Contacts are viscoelastic (a damping ratio), the grasp preload is real (motor 1 pushes the
  moving fingertip into the cube against the fixed one), and the motors have moving mass,
  viscous friction, a first-order electrical lag and a force limit.
* Linear motor 2 pushes the configured vertex through a stiff probe that can only push.

Small motions: the cube's pose is a displacement screw ``[d; theta]`` about its rest pose, and
its dynamics are ``m dd/dt^2 = F``, ``I dtheta/dt^2 = M`` (a cube's inertia is isotropic), with
gravity and the support F2 cancelling (the paper's F2 carries the weight through the cube's top
centre, so it adds no moment). Integrated by semi-implicit Euler at ``physics_rate`` (1 kHz by
default, far above the contact modes near 50 Hz). Pure numpy; no rclpy.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from softgrip_ros.errors import ConfigError
from softgrip_ros.model.grasp import FloatArray
from softgrip_ros.model.rig import RigDescription

GRAVITY = 9.80665  # m/s^2, standard


@dataclass(frozen=True)
class MotorParams:
    """One linear motor as the physics sees it (SI units)."""

    max_force: float
    moving_mass: float
    viscous_friction: float
    electrical_time_constant: float


@dataclass(frozen=True)
class PhysicsParams:
    """What the physics needs beyond the model's rig description."""

    grasp_motor: MotorParams
    push_motor: MotorParams
    contact_offsets: tuple[tuple[float, float], ...]
    damping_ratio: float = 0.15
    rings: int = 6
    sectors: int = 12
    pusher_stiffness: float = 2.0e4
    rate_hz: float = 1000.0


@dataclass
class PhysicsState:
    """Everything that evolves: cube screw and its rate, and each motor's rod and force."""

    pose: FloatArray            # [d; theta], m and rad, about the rest pose
    twist: FloatArray           # [v; omega], m/s and rad/s
    rod_position: FloatArray    # (2,) m along each motor's axis, 0 = touching at rest
    rod_velocity: FloatArray    # (2,) m/s
    motor_force: FloatArray     # (2,) N, after the electrical lag
    time: float = 0.0


@dataclass(frozen=True)
class Measurements:
    """The true values at one instant, as sensors and ground truth would report them."""

    time: float
    pose: FloatArray
    twist: FloatArray
    acceleration: FloatArray      # [a; alpha] of the cube centre, object frame
    contact_forces: FloatArray    # (2, 3) force of each fingertip on the cube, object frame
    contact_moments: FloatArray   # (2, 3) their moments about the cube centre
    grasp_load: float             # N, load cell 1: fingertip on motor 1, compressive positive
    push_load: float              # N, load cell 2: motor 2's probe force, pushing positive
    motor_force: FloatArray       # (2,) N actuator forces
    indentation: FloatArray       # (2,) m at each contact centre


class _Contact:
    """Precomputed geometry and material constants of one fingertip's contact bed."""

    def __init__(self, rig: RigDescription, index: int, offset: tuple[float, float],
                 rings: int, sectors: int) -> None:
        tip = rig.fingertips[index]
        frame = tip.frame
        self.normal = frame.rotation[:, 2]
        t1, t2 = frame.rotation[:, 0], frame.rotation[:, 1]
        radius = tip.geometry.radius
        self.radius = radius
        self.e_star = tip.geometry.e_star
        self.g_star = tip.geometry.g_star
        self.k_bed = 2.0 * self.e_star / (math.pi * math.sqrt(radius))
        # The grid reaches the fingertip's rim: no contact can be wider than the hemisphere.
        edges = np.linspace(0.0, radius, rings + 1)
        rho = 0.5 * (edges[:-1] + edges[1:])
        ring_area = math.pi * (edges[1:] ** 2 - edges[:-1] ** 2)
        phi = (np.arange(sectors) + 0.5) * 2.0 * math.pi / sectors
        rho_grid = np.repeat(rho, sectors)
        self.area = np.repeat(ring_area / sectors, sectors)
        self.rho_sq_over_r = rho_grid ** 2 / radius
        centre = frame.position + offset[0] * t1 + offset[1] * t2
        local = (np.outer(rho_grid * np.cos(np.tile(phi, rings)), t1)
                 + np.outer(rho_grid * np.sin(np.tile(phi, rings)), t2))
        self.points = centre + local  # (N, 3) object frame, fixed to the fingertip
        self.centre = centre
        # Point displacement u_i = d + theta x p_i = J_i [d; theta]; stacking J_i gives every
        # point's motion in one product, and J^T maps point forces back to a wrench about the
        # cube centre (moment p_i x f_i) in one more.
        count = len(self.points)
        jac = np.zeros((count, 3, 6))
        jac[:, :, :3] = np.eye(3)
        px, py, pz = self.points.T
        jac[:, 0, 4], jac[:, 0, 5] = pz, -py
        jac[:, 1, 3], jac[:, 1, 5] = -pz, px
        jac[:, 2, 3], jac[:, 2, 4] = py, -px
        self.jacobian = jac.reshape(count * 3, 6)
        self.normal_jacobian = np.einsum('j,ijk->ik', self.normal, jac)
        self.centre_normal_row = np.concatenate([self.normal, np.cross(self.centre, self.normal)])


class RigPhysics:
    """The fake rig's plant; step it with the two motor drives (fractions of full force).

    Both contact beds are evaluated together: their points are stacked (the same grid under
    each fingertip), so a step costs the same few dozen array operations whatever the grid.
    """

    def __init__(self, rig: RigDescription, params: PhysicsParams) -> None:
        if len(rig.fingertips) != 2:
            raise ConfigError('the fake rig simulates exactly two fingertips '
                              f'(motor 1 and the fixed plate), got {len(rig.fingertips)}')
        if len(params.contact_offsets) != 2:
            raise ConfigError('fake_rig.contact_offsets needs one [t1, t2] pair per fingertip')
        self.rig = rig
        self.params = params
        self.dt = 1.0 / params.rate_hz
        self.mass = rig.mass
        self.inertia = rig.mass * rig.edge_length ** 2 / 6.0
        self._inverse_mass = np.array([1.0 / self.mass] * 3 + [1.0 / self.inertia] * 3)
        contacts = [_Contact(rig, k, params.contact_offsets[k], params.rings, params.sectors)
                    for k in range(2)]
        per = len(contacts[0].points)
        self._per = per
        # (2, M) per-point arrays and (2, ...) per-contact constants.
        self._normals = np.array([c.normal for c in contacts])
        self._radius = np.array([c.radius for c in contacts])
        self._e_star = np.array([c.e_star for c in contacts])
        self._g_star = np.array([c.g_star for c in contacts])
        self._k_bed = np.array([c.k_bed for c in contacts])[:, None]
        self._area = np.array([c.area for c in contacts])
        self._rho_sq_over_r = np.array([c.rho_sq_over_r for c in contacts])
        self._rho_sq = self._rho_sq_over_r * self._radius[:, None]
        self._jn = np.array([c.normal_jacobian for c in contacts])            # (2, M, 6)
        jac = np.array([c.jacobian.reshape(per, 3, 6) for c in contacts])     # (2, M, 3, 6)
        # Tangential part of each point's motion: (I - n n^T) J, precomputed.
        projector = np.eye(3) - np.einsum('ki,kj->kij', self._normals, self._normals)
        self._jt = np.einsum('kab,kmbj->kmaj', projector, jac).reshape(2, per * 3, 6)
        self._centre_rows = np.array([c.centre_normal_row for c in contacts])  # (2, 6)
        self._twist_rows = np.concatenate([np.zeros((2, 3)), self._normals], axis=1)
        self._points = [c.points for c in contacts]
        axis, point = rig.external_force.direction, rig.external_force.point
        # Motion of the vertex along the probe axis per [d; theta], and the wrench per newton.
        self._probe_row = np.concatenate([axis, np.cross(point, axis)])
        self._motors = (params.grasp_motor, params.push_motor)
        self._lag = np.array([1.0 - math.exp(-self.dt / m.electrical_time_constant)
                              for m in self._motors])
        self._full_force = np.array([m.max_force for m in self._motors])
        self._friction = np.array([m.viscous_friction for m in self._motors])
        self._rod_mass = np.array([m.moving_mass for m in self._motors])
        self.state = PhysicsState(np.zeros(6), np.zeros(6), np.zeros(2), np.zeros(2),
                                  np.zeros(2))
        # Where each contact was made (the stick reference of its tangential springs).
        self._stick = np.zeros((2, 6))
        self._touching = np.zeros(2, dtype=bool)
        self._last = self._forces(self.state)

    # Forces ----------------------------------------------------------------------------------

    def _overlap(self, s: PhysicsState) -> FloatArray:
        """Return each point's overlap (2, M): apex advance less face motion less curvature."""
        apex = np.array([s.rod_position[0], 0.0])
        return apex[:, None] - self._jn @ s.pose - self._rho_sq_over_r

    def _shares(self, inside: FloatArray, contact_radius: FloatArray) -> FloatArray:
        """Return each point's share of its contact's tangential stiffness, (2, M).

        Weighted like Hertz pressure, sqrt(1 - r^2/a^2), which falls to zero at the rim, so a
        ring that enters or leaves the contact as the load changes moves the total smoothly.
        """
        a_sq = np.maximum(contact_radius * contact_radius, 1e-30)[:, None]
        weight = self._area * np.sqrt(np.maximum(1.0 - self._rho_sq / a_sq, 0.0)) * inside
        total = weight.sum(axis=1)
        if total.min() <= 0.0:
            # A contact touching only through tilt, with no overlap at its centre, shares by
            # area; one not touching at all has nothing to share.
            flat = self._area * inside
            weight = np.where((total > 0.0)[:, None], weight, flat)
            total = np.maximum(weight.sum(axis=1), 1e-300)
        return weight / total[:, None]

    def _forces(self, s: PhysicsState) -> tuple:
        overlap = self._overlap(s)
        inside = overlap > 0.0
        self._update_stick(s, inside)
        indentation = np.maximum(np.array([s.rod_position[0], 0.0]) - self._centre_rows @ s.pose,
                                 0.0)
        contact_radius = np.sqrt(self._radius * indentation)
        share = self._shares(inside, contact_radius)
        kn = 2.0 * self._e_star * contact_radius
        kt = 8.0 * self._g_star * contact_radius
        zeta = self.params.damping_ratio
        # Viscous parts from the contact's damping ratio: normal and sliding against the cube's
        # mass, twisting about the normal against its inertia (that mode is soft and would
        # otherwise ring for seconds).
        cn = (2.0 * zeta) * np.sqrt(kn * self.mass)
        ct = (2.0 * zeta) * np.sqrt(kt * self.mass)
        k_twist = kt * (share * self._rho_sq).sum(axis=1)
        c_twist = (2.0 * zeta) * np.sqrt(k_twist * self.inertia)
        closing = np.array([s.rod_velocity[0], 0.0])[:, None] - self._jn @ s.twist
        pressure = self._k_bed * np.sqrt(np.maximum(overlap, 0.0))
        # A soft contact pushes and never pulls, damping included.
        normal = np.maximum(pressure * self._area + cn[:, None] * share * closing, 0.0)
        count = self._per
        shear = np.matmul(self._jt, (s.pose - self._stick)[:, :, None]).reshape(2, count, 3)
        sliding = (self._jt @ s.twist).reshape(2, count, 3)
        tangential = -(shear * (kt[:, None] * share)[:, :, None]
                       + sliding * (ct[:, None] * share)[:, :, None])
        contact_wrenches = (np.matmul(normal[:, None, :], self._jn)[:, 0, :]
                            + np.matmul(tangential.reshape(2, 1, 3 * count), self._jt)[:, 0, :])
        contact_wrenches -= (c_twist * (self._twist_rows @ s.twist))[:, None] * self._twist_rows
        normal_loads = normal.sum(axis=1)
        wrench = contact_wrenches.sum(axis=0)
        # Motor 2's probe on the vertex: a stiff spring-damper that only pushes.
        push = 0.0
        penetration = s.rod_position[1] - float(self._probe_row @ s.pose)
        if penetration > 0.0:
            kp = self.params.pusher_stiffness
            cp = 2.0 * zeta * math.sqrt(kp * self.mass)
            closing_probe = s.rod_velocity[1] - float(self._probe_row @ s.twist)
            push = max(kp * penetration + cp * closing_probe, 0.0)
            wrench = wrench + push * self._probe_row
        return wrench, contact_wrenches, normal_loads, push, indentation

    def _update_stick(self, s: PhysicsState, inside: FloatArray) -> None:
        """Re-anchor a contact's tangential springs where it touches down again.

        Stick, no slip: the springs pull a contact back to where it was made, not to the cube's
        rest pose, so a cube that drifted while free is not yanked when it is grasped again.
        """
        touching = inside.any(axis=1)
        new = touching & ~self._touching
        if new.any():
            self._stick[new] = s.pose
        self._touching = touching

    # Stepping --------------------------------------------------------------------------------

    def step(self, drive: tuple[float, float] | FloatArray) -> Measurements:
        """Advance one physics period with the motor drives in [-1, 1] (clipped; nan is 0)."""
        s = self.state
        dt = self.dt
        wrench, _, normal_loads, push, _ = self._last
        first, second = (float(v) for v in drive)
        target = np.array([min(max(v, -1.0), 1.0) if v == v else 0.0 for v in (first, second)])
        # Electrical lag: the exact first-order response over one period.
        s.motor_force += self._lag * (target * self._full_force - s.motor_force)
        # Rods: actuator force against friction and the load they push.
        loads = np.array([normal_loads[0], push])
        s.rod_velocity += (s.motor_force - self._friction * s.rod_velocity - loads) \
            / self._rod_mass * dt
        s.rod_position += s.rod_velocity * dt
        acceleration = wrench * self._inverse_mass
        s.twist += acceleration * dt
        s.pose += s.twist * dt
        s.time += dt
        self._last = self._forces(s)
        return self.measure(acceleration)

    def measure(self, acceleration: FloatArray | None = None) -> Measurements:
        """Return the true values at the current state."""
        s = self.state
        wrench, contact_wrenches, normal_loads, push, indentation = self._last
        if acceleration is None:
            acceleration = wrench * self._inverse_mass
        # _forces makes fresh arrays each step, so only the state's own arrays need copying.
        return Measurements(s.time, s.pose.copy(), s.twist.copy(), acceleration,
                            contact_wrenches[:, :3], contact_wrenches[:, 3:],
                            float(normal_loads[0]), float(push), s.motor_force.copy(),
                            indentation)

    def energy(self) -> float:
        """Return kinetic plus elastic energy (J): cube, rods, contact beds and probe."""
        s = self.state
        kinetic = 0.5 * self.mass * float(s.twist[:3] @ s.twist[:3]) \
            + 0.5 * self.inertia * float(s.twist[3:] @ s.twist[3:]) \
            + 0.5 * float(self._rod_mass @ s.rod_velocity ** 2)
        overlap = np.maximum(self._overlap(s), 0.0)
        # Integral of k sqrt(h) dh over each point's area.
        elastic = float(((2.0 / 3.0) * self._k_bed * overlap ** 1.5 * self._area).sum())
        indentation = np.maximum(np.array([s.rod_position[0], 0.0]) - self._centre_rows @ s.pose,
                                 0.0)
        contact_radius = np.sqrt(self._radius * indentation)
        share = self._shares(overlap > 0.0, contact_radius)
        kt = 8.0 * self._g_star * contact_radius
        shear = np.matmul(self._jt, (s.pose - self._stick)[:, :, None]).reshape(2, -1, 3)
        elastic += 0.5 * float((kt[:, None] * share * (shear ** 2).sum(axis=2)).sum())
        penetration = s.rod_position[1] - float(self._probe_row @ s.pose)
        if penetration > 0.0:
            elastic += 0.5 * self.params.pusher_stiffness * penetration ** 2
        return kinetic + elastic

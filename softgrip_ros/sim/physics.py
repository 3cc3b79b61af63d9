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
    """The fake rig's plant; step it with the two motor drives (fractions of full force)."""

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
        self._contacts = [_Contact(rig, k, params.contact_offsets[k], params.rings,
                                   params.sectors) for k in range(2)]
        # Motor axes: motor 1 drives fingertip 0 along its normal; fingertip 1 is fixed.
        self._axes = np.array([self._contacts[0].normal, rig.external_force.direction])
        axis, point = rig.external_force.direction, rig.external_force.point
        # Motion of the vertex along the probe axis per [d; theta], and the wrench per newton.
        self._probe_row = np.concatenate([axis, np.cross(point, axis)])
        self._motors = (params.grasp_motor, params.push_motor)
        self.state = PhysicsState(np.zeros(6), np.zeros(6), np.zeros(2), np.zeros(2),
                                  np.zeros(2))
        # Where each contact was made (the stick reference of its tangential springs).
        self._stick = [np.zeros(6), np.zeros(6)]
        self._touching = [False, False]
        self._update_stick(self.state)
        self._last = self._forces(self.state)

    # Forces ----------------------------------------------------------------------------------

    def _contact_state(self, c: _Contact, apex: float, pose: FloatArray) -> tuple:
        """Return overlap per point, the in-contact mask, centre indentation and radius."""
        normal_disp = c.normal_jacobian @ pose
        overlap = apex - normal_disp - c.rho_sq_over_r
        inside = overlap > 0.0
        indentation = max(apex - float(c.centre_normal_row @ pose), 0.0)
        return overlap, inside, indentation, math.sqrt(c.radius * indentation)

    def _forces(self, s: PhysicsState) -> tuple:
        wrench = np.zeros(6)
        contact_wrenches = np.zeros((2, 6))
        normal_loads = np.zeros(2)
        indentation = np.zeros(2)
        zeta = self.params.damping_ratio
        for k, c in enumerate(self._contacts):
            apex = s.rod_position[0] if k == 0 else 0.0
            apex_rate = s.rod_velocity[0] if k == 0 else 0.0
            overlap, inside, indentation[k], contact_radius = self._contact_state(c, apex, s.pose)
            if not inside.any():
                continue
            share = self._tangential_share(c, inside, contact_radius)
            kn = 2.0 * c.e_star * contact_radius
            kt = 8.0 * c.g_star * contact_radius
            # Viscous parts from the contact's damping ratio: normal and sliding against the
            # cube's mass, twisting about the normal against its inertia (that mode is soft and
            # would otherwise ring for seconds).
            cn = 2.0 * zeta * math.sqrt(kn * self.mass)
            ct = 2.0 * zeta * math.sqrt(kt * self.mass)
            k_twist = kt * float(share @ (c.rho_sq_over_r * c.radius))
            c_twist = 2.0 * zeta * math.sqrt(k_twist * self.inertia)
            closing = apex_rate - c.normal_jacobian @ s.twist
            pressure = c.k_bed * np.sqrt(np.where(inside, overlap, 0.0))
            # A soft contact pushes and never pulls, damping included.
            normal = np.maximum(pressure * c.area + cn * share * closing, 0.0)
            shear = (c.jacobian @ (s.pose - self._stick[k])).reshape(-1, 3)
            shear -= np.outer(shear @ c.normal, c.normal)
            velocity = (c.jacobian @ s.twist).reshape(-1, 3)
            sliding = velocity - np.outer(velocity @ c.normal, c.normal)
            point_forces = (np.outer(normal, c.normal) - (kt * share)[:, None] * shear
                            - (ct * share)[:, None] * sliding)
            contact_wrenches[k] = c.jacobian.T @ point_forces.ravel()
            contact_wrenches[k, 3:] -= c_twist * float(s.twist[3:] @ c.normal) * c.normal
            normal_loads[k] = float(normal.sum())
            wrench += contact_wrenches[k]
        # Motor 2's probe on the vertex: a stiff spring-damper that only pushes.
        push = 0.0
        penetration = s.rod_position[1] - float(self._probe_row @ s.pose)
        if penetration > 0.0:
            kp = self.params.pusher_stiffness
            cp = 2.0 * zeta * math.sqrt(kp * self.mass)
            closing = s.rod_velocity[1] - float(self._probe_row @ s.twist)
            push = max(kp * penetration + cp * closing, 0.0)
            wrench += push * self._probe_row
        return wrench, contact_wrenches, normal_loads, push, indentation

    def _update_stick(self, s: PhysicsState) -> None:
        """Re-anchor a contact's tangential springs where it touches down again.

        Stick, no slip: the springs pull a contact back to where it was made, not to the cube's
        rest pose, so a cube that drifted while free is not yanked when it is grasped again.
        """
        for k, c in enumerate(self._contacts):
            apex = s.rod_position[0] if k == 0 else 0.0
            touching = bool((apex - c.normal_jacobian @ s.pose - c.rho_sq_over_r > 0.0).any())
            if touching and not self._touching[k]:
                self._stick[k] = s.pose.copy()
            self._touching[k] = touching

    @staticmethod
    def _tangential_share(c: _Contact, inside: FloatArray, contact_radius: float) -> FloatArray:
        """Return each point's share of the tangential stiffness, weighted like Hertz pressure.

        Weights sqrt(1 - r^2/a^2) fall to zero at the rim, so a ring that enters or leaves
        the contact as the load changes moves the total smoothly rather than in steps.
        """
        if contact_radius <= 0.0:
            return c.area * inside / max(float((c.area * inside).sum()), 1e-30)
        rim = 1.0 - c.rho_sq_over_r * c.radius / contact_radius ** 2
        weight = c.area * np.sqrt(np.clip(rim, 0.0, 1.0)) * inside
        total = float(weight.sum())
        if total <= 0.0:
            weight = c.area * inside
            total = float(weight.sum())
        return weight / total

    # Stepping --------------------------------------------------------------------------------

    def step(self, drive: tuple[float, float] | FloatArray) -> Measurements:
        """Advance one physics period with the motor drives in [-1, 1] (clipped)."""
        s = self.state
        dt = self.dt
        wrench, _, normal_loads, push, _ = self._last
        drive = np.clip(np.nan_to_num(np.asarray(drive, dtype=float), nan=0.0), -1.0, 1.0)
        # Electrical lag: exact first-order response over one period.
        for i, motor in enumerate(self._motors):
            target = drive[i] * motor.max_force
            alpha = 1.0 - math.exp(-dt / motor.electrical_time_constant)
            s.motor_force[i] += alpha * (target - s.motor_force[i])
        # Rods: actuator force against friction and the load they push.
        loads = np.array([normal_loads[0], push])
        for i, motor in enumerate(self._motors):
            accel = (s.motor_force[i] - motor.viscous_friction * s.rod_velocity[i]
                     - loads[i]) / motor.moving_mass
            s.rod_velocity[i] += accel * dt
            s.rod_position[i] += s.rod_velocity[i] * dt
        acceleration = wrench * self._inverse_mass
        s.twist += acceleration * dt
        s.pose += s.twist * dt
        s.time += dt
        self._update_stick(s)
        self._last = self._forces(s)
        return self.measure(acceleration)

    def measure(self, acceleration: FloatArray | None = None) -> Measurements:
        """Return the true values at the current state."""
        s = self.state
        wrench, contact_wrenches, normal_loads, push, indentation = self._last
        if acceleration is None:
            acceleration = wrench * self._inverse_mass
        return Measurements(s.time, s.pose.copy(), s.twist.copy(), acceleration,
                            contact_wrenches[:, :3].copy(), contact_wrenches[:, 3:].copy(),
                            float(normal_loads[0]), float(push), s.motor_force.copy(),
                            indentation.copy())

    def energy(self) -> float:
        """Return kinetic plus elastic energy (J): cube, rods and contact beds."""
        s = self.state
        kinetic = 0.5 * self.mass * float(s.twist[:3] @ s.twist[:3]) \
            + 0.5 * self.inertia * float(s.twist[3:] @ s.twist[3:])
        kinetic += sum(0.5 * m.moving_mass * float(v) ** 2
                       for m, v in zip(self._motors, s.rod_velocity))
        elastic = 0.0
        for k, c in enumerate(self._contacts):
            apex = s.rod_position[0] if k == 0 else 0.0
            overlap, inside, _, contact_radius = self._contact_state(c, apex, s.pose)
            # Integral of k sqrt(h) dh over each point's area.
            elastic += float((2.0 / 3.0) * c.k_bed
                             * (np.maximum(overlap, 0.0) ** 1.5 * c.area).sum())
            if inside.any():
                kt = 8.0 * c.g_star * contact_radius
                share = self._tangential_share(c, inside, contact_radius)
                shear = (c.jacobian @ (s.pose - self._stick[k])).reshape(-1, 3)
                shear -= np.outer(shear @ c.normal, c.normal)
                elastic += 0.5 * kt * float(share @ (shear ** 2).sum(axis=1))
        penetration = s.rod_position[1] - float(self._probe_row @ s.pose)
        if penetration > 0.0:
            elastic += 0.5 * self.params.pusher_stiffness * penetration ** 2
        return kinetic + elastic

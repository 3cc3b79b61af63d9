"""Grasp stiffness of several soft contacts on one rigid object, forward and inverse.

Conventions, held by tests:

* Object frame: origin at the object's centre; a contact frame has its origin at the centre
  of the patch, z along the normal into the object, x and y tangential (columns of ``R``).
* Wrench transform from a contact frame to the object frame, ordering [force; moment]:
  ``T = [[R, 0], [P R, R]]`` with ``P`` the cross-product matrix of the contact position.
  A displacement screw of the object [d; theta] seen at the contact is ``T^T D``, so
  ``K_G = sum_k T_k K_c,k T_k^T`` and ``W = K_G D`` for a small external wrench ``W``.
* Contact forces on the object, in each contact frame: the grasp preload along +z minus the
  elastic part ``K_c,k T_k^T D``.
* The model is linear (small displacements); :func:`pose_from_displacement` reads the rotation
  part of ``D`` as a rotation vector.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
import math

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.linalg import lapack
from scipy.spatial.transform import Rotation

from softgrip_ros.errors import ConfigError, UnobservableError

FloatArray = NDArray[np.float64]

#: Above this noise amplification an inferred force would be mostly noise: with IMU noise of
#: 1e-4 rad on rotations of 1e-3 rad, a condition of 1e4 already turns 10 % into 1000x.
DEFAULT_MAX_CONDITION = 1.0e4
#: A rotation response below this fraction of the largest possible one is rounding noise.
OBSERVABLE = 1.0e-12
#: The linear model holds for small motions; past these a prediction is flagged (rad, m).
SMALL_ROTATION = 0.1
SMALL_TRANSLATION = 0.01
#: A scaled K_G whose eigenvalues span more than this is singular for every practical purpose.
MAX_STIFFNESS_CONDITION = 1.0e12


def skew(v: ArrayLike) -> FloatArray:
    """Return the cross-product matrix of a 3-vector: ``skew(a) @ b == a x b``."""
    x, y, z = np.asarray(v, dtype=float)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def finite_vector(name: str, value: ArrayLike, size: int = 3) -> FloatArray:
    """Return ``value`` as a float vector of ``size`` finite entries, or raise ConfigError."""
    try:
        vec = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ConfigError(f'{name} must be {size} numbers, got {value!r}') from None
    if vec.size != size or not np.all(np.isfinite(vec)):
        raise ConfigError(f'{name} must be {size} finite numbers, got {value!r}')
    return vec


@dataclass(frozen=True)
class ContactFrame:
    """Pose of a contact frame in the object frame: position (m) and axes as columns of R."""

    position: FloatArray
    rotation: FloatArray

    @classmethod
    def from_normal(cls, position: ArrayLike, normal: ArrayLike,
                    tangent: ArrayLike) -> ContactFrame:
        """Build a frame from its normal (into the object) and a tangential x direction.

        The tangent is made orthogonal to the normal, so a slightly skewed one is accepted;
        one parallel to the normal is refused.
        """
        p = finite_vector('contact position', position)
        z = finite_vector('contact normal', normal)
        t = finite_vector('contact tangent', tangent)
        z_norm = np.linalg.norm(z)
        if z_norm < 1e-12:
            raise ConfigError('contact normal must not be the zero vector')
        z = z / z_norm
        x = t - z * (t @ z)
        x_norm = np.linalg.norm(x)
        if x_norm < 1e-6 * max(np.linalg.norm(t), 1e-300):
            raise ConfigError('contact tangent must not be parallel to the normal')
        x = x / x_norm
        y = np.cross(z, x)
        return cls(p, np.column_stack([x, y, z]))

    def wrench_transform(self) -> FloatArray:
        """Return T (6x6) mapping a wrench in this contact frame to the object frame."""
        t = np.zeros((6, 6))
        t[:3, :3] = self.rotation
        t[3:, 3:] = self.rotation
        t[3:, :3] = skew(self.position) @ self.rotation
        return t


def grasp_stiffness(frames: Sequence[ContactFrame],
                    contact_stiffnesses: Sequence[ArrayLike]) -> FloatArray:
    """Return K_G = sum_k T_k K_c,k T_k^T (6x6) in the object frame."""
    if len(frames) != len(contact_stiffnesses) or not frames:
        raise ConfigError('need one contact stiffness per contact frame, and at least one')
    k_g = np.zeros((6, 6))
    for index, (frame, k_c) in enumerate(zip(frames, contact_stiffnesses)):
        k = np.asarray(k_c, dtype=float)
        if k.shape != (6, 6) or not np.all(np.isfinite(k)):
            raise ConfigError(f'contact stiffness {index} must be a finite 6x6 matrix, '
                              f'got shape {k.shape}')
        if not np.allclose(k, k.T, rtol=1e-9, atol=1e-12 * np.abs(k).max()):
            raise ConfigError(f'contact stiffness {index} must be symmetric')
        t = frame.wrench_transform()
        k_g += t @ k @ t.T
    return k_g


def force_wrench(force: ArrayLike, at: ArrayLike) -> FloatArray:
    """Return the wrench [F; r x F] (object frame) of a force F applied at point r."""
    f = finite_vector('force', force)
    r = finite_vector('point of application', at)
    return np.concatenate([f, np.cross(r, f)])


@dataclass(frozen=True)
class ObjectPose:
    """Predicted pose of the object relative to its unloaded pose."""

    position: FloatArray
    quaternion_xyzw: FloatArray
    rotation_vector: FloatArray


def pose_from_displacement(displacement: ArrayLike) -> ObjectPose:
    """Return the pose reached by a small displacement screw [d; theta]."""
    d = finite_vector('displacement screw', displacement, 6)
    rotation = Rotation.from_rotvec(d[3:])
    return ObjectPose(d[:3].copy(), rotation.as_quat(), d[3:].copy())


class ForceEstimate:
    """An external force inferred from a measured rotation of the object.

    The force is ``magnitude * direction`` (N; direction a unit vector in the object frame).
    ``condition`` is how much the inversion magnifies rotation noise: the condition number of
    the rotation-from-force map, or for a known direction the ratio of the strongest rotation a
    unit force at that point could cause to the one this direction causes. ``residual`` is the
    rotation (rad) the force leaves unexplained.
    One is made per estimator update, so the force vector is formed only when asked for.
    """

    __slots__ = ('magnitude', 'direction', 'condition', 'residual')

    def __init__(self, magnitude: float, direction: FloatArray, condition: float,
                 residual: float) -> None:
        self.magnitude = magnitude
        self.direction = direction
        self.condition = condition
        self.residual = residual

    @property
    def force(self) -> FloatArray:
        """Return the force vector (N, object frame)."""
        return self.magnitude * self.direction

    def __repr__(self) -> str:
        return (f'ForceEstimate(force={self.force.tolist()}, condition={self.condition:.3g}, '
                f'residual={self.residual:.3g})')


class ForceInverter:
    """Infers the external force at a fixed point from object rotations, cheaply per update.

    With ``direction`` given only the magnitude is unknown (3 equations, 1 unknown, least
    squares). Without it the full force vector is solved for, which a symmetric grasp cannot
    observe: a force through the object's centre turns nothing, and such a geometry is refused.
    """

    def __init__(self, compliance: FloatArray, at: ArrayLike, direction: ArrayLike | None = None,
                 max_condition: float = DEFAULT_MAX_CONDITION) -> None:
        r = finite_vector('point of application', at)
        # Rotation per unit force at r: theta = C[3:, :3] F + C[3:, 3:] (r x F).
        rotation_map = compliance[3:, :3] + compliance[3:, 3:] @ skew(r)
        # What a unit force could turn the object by at most, if nothing cancelled: the yardstick
        # for "does not rotate" below, so cancellation to rounding noise is caught.
        scale = float(np.linalg.norm(compliance[3:, :3])
                      + np.linalg.norm(compliance[3:, 3:]) * np.linalg.norm(r))
        if np.linalg.norm(rotation_map) <= OBSERVABLE * scale:
            raise UnobservableError('a force at this point does not rotate the object at all')
        if direction is None:
            self._direction = None
            self.condition = float(np.linalg.cond(rotation_map))
            if not math.isfinite(self.condition) or self.condition > max_condition:
                raise UnobservableError(
                    f'the rotation does not determine a force at {r.tolist()} (condition '
                    f'number {self.condition:.3g} > {max_condition:.3g}); give its direction')
            self._inverse = np.linalg.inv(rotation_map)
        else:
            u = finite_vector('force direction', direction)
            norm = np.linalg.norm(u)
            if norm < 1e-12:
                raise ConfigError('force direction must not be the zero vector')
            u = u / norm
            column = rotation_map @ u
            # How much weaker this force's rotation is than the strongest a unit force at this
            # point could cause: the factor by which IMU noise is magnified in the answer.
            response = float(np.linalg.norm(column))
            self.condition = scale / response if response > 0.0 else math.inf
            if self.condition > max_condition:
                raise UnobservableError(
                    f'a force along {u.tolist()} at {r.tolist()} barely rotates the object '
                    f'(noise amplification {self.condition:.3g} > {max_condition:.3g})')
            self._direction = u
            self._column_list = column.tolist()
            self._column_sq = response * response

    def solve(self, rotation: ArrayLike) -> ForceEstimate:
        """Return the force that best explains a measured rotation vector (rad)."""
        theta = np.asarray(rotation, dtype=float)
        if theta.shape != (3,):
            raise ConfigError(f'rotation must be 3 numbers, got shape {theta.shape}')
        if self._direction is None:
            force = self._inverse @ theta
            magnitude = float(np.linalg.norm(force))
            if not math.isfinite(magnitude):
                raise ConfigError('rotation must be finite')
            direction = force / magnitude if magnitude > 0.0 else np.zeros(3)
            # A square, well-conditioned system is solved exactly.
            return ForceEstimate(magnitude, direction, self.condition, 0.0)
        # One unknown, least squares: f = a.theta / |a|^2, and the unexplained part by
        # Pythagoras, which saves forming theta - a f. Three-element dot products are cheaper
        # in plain floats than as numpy calls, and this runs on every estimator update.
        t0, t1, t2 = theta.tolist()
        a0, a1, a2 = self._column_list
        along = a0 * t0 + a1 * t1 + a2 * t2
        total = t0 * t0 + t1 * t1 + t2 * t2
        if not math.isfinite(total):
            raise ConfigError('rotation must be finite')
        magnitude = along / self._column_sq
        residual = math.sqrt(max(total - magnitude * along, 0.0))
        return ForceEstimate(magnitude, self._direction, self.condition, residual)


def _fmt(vector: FloatArray) -> str:
    return '[' + ', '.join(f'{v:.3g}' for v in vector) + ']'


def spd_inverse(matrix: FloatArray) -> FloatArray:
    """Return the inverse of a symmetric positive-definite 6x6 matrix, through Cholesky.

    Raises UnobservableError when the matrix is not positive definite: the contacts do not
    restrain every motion. LAPACK directly, because scipy.linalg's wrappers cost more than the
    factorisation at this size.
    """
    if not math.isfinite(matrix.sum()):
        raise ConfigError('the grasp stiffness has non-finite entries')
    diagonal = matrix.diagonal()
    if not diagonal.min() > 0.0:
        raise UnobservableError(
            'the grasp stiffness is singular: the contacts do not restrain every motion')
    # Factorise the matrix scaled to a unit diagonal, so that N/m and N*m/rad entries compare
    # fairly in the condition estimate; K^-1 = D (D K D)^-1 D.
    scale = 1.0 / np.sqrt(diagonal)
    scaled = matrix * scale[:, None] * scale
    factor, info = lapack.dpotrf(scaled, lower=False, clean=True)
    if info != 0:
        raise UnobservableError(
            'the grasp stiffness is singular: the contacts do not restrain every motion')
    rcond, _ = lapack.dpocon(factor, float(np.abs(scaled).sum(axis=0).max()))
    if rcond * MAX_STIFFNESS_CONDITION < 1.0:
        raise UnobservableError(
            'the grasp stiffness is singular: the contacts do not restrain every motion '
            f'(scaled condition number about {1.0 / max(rcond, 1e-300):.3g})')
    upper, info = lapack.dpotri(factor, lower=False)
    if info != 0:
        raise UnobservableError('the grasp stiffness could not be inverted')
    inverse = upper + upper.T
    inverse.flat[::7] *= 0.5
    return inverse * scale[:, None] * scale


@dataclass(frozen=True)
class GraspPrediction:
    """Forward result: displacement screw, predicted pose and per-contact wrenches.

    ``small_displacement`` says whether the motion is inside the linear model's range
    (rotation <= SMALL_ROTATION rad, translation <= SMALL_TRANSLATION m); outside it the numbers
    are the linear model's extrapolation, not a prediction.
    """

    displacement: FloatArray
    pose: ObjectPose
    contact_wrenches: FloatArray
    contact_wrenches_object: FloatArray

    @property
    def small_displacement(self) -> bool:
        """Return whether the predicted motion is small enough for the linear model."""
        d = self.displacement
        return bool(np.linalg.norm(d[3:]) <= SMALL_ROTATION
                    and np.linalg.norm(d[:3]) <= SMALL_TRANSLATION)


class GraspStiffness:
    """K_G of a grasp, factorised once for repeated forward and inverse use.

    Raises UnobservableError when K_G is singular: the contacts do not restrain every motion,
    so no finite displacement answers an arbitrary wrench.
    """

    def __init__(self, frames: Sequence[ContactFrame], contact_stiffnesses: Sequence[ArrayLike],
                 preloads: ArrayLike | None = None, *, matrix: FloatArray | None = None,
                 transforms: FloatArray | None = None, check_balance: bool = True,
                 free: tuple[int, FloatArray] | None = None) -> None:
        # matrix and transforms let a caller that already holds them (GraspModel rebuilding
        # K_G for each new grasp force) skip recomputing them.
        self.frames = tuple(frames)
        self._transforms = (np.array([frame.wrench_transform() for frame in self.frames])
                            if transforms is None else transforms)
        self.contact_stiffnesses = np.asarray(contact_stiffnesses, dtype=float)
        self.matrix = (grasp_stiffness(self.frames, self.contact_stiffnesses)
                       if matrix is None else matrix)
        count = len(self.frames)
        self.preloads = (np.zeros(count) if preloads is None
                         else np.asarray(preloads, dtype=float))
        if self.preloads.shape != (count,) or not math.isfinite(self.preloads.sum()):
            raise ConfigError(f'preloads must be {count} finite numbers, got {preloads!r}')
        if check_balance and self.preloads.any():
            # Each preload pushes along its contact normal (column 2 of T); together they must
            # hold the object still, or the linear model about this pose describes nothing.
            net = self._transforms[:, :, 2].T @ self.preloads
            size = float(np.abs(self.preloads).sum())
            reach = float(np.abs(self._transforms[:, 3:, :3]).max()) or 1.0
            if (np.linalg.norm(net[:3]) > 1e-6 * size
                    or np.linalg.norm(net[3:]) > 1e-6 * size * reach):
                raise ConfigError(
                    f'the grasp preloads do not balance (net force {_fmt(net[:3])} N, net '
                    f'moment {_fmt(net[3:])} N*m): the fingertips must press against each '
                    'other')
        # free: (contact k, unit twist e) when contact k's fingertip yields along e (a force-
        # controlled motor); the matrix then already has that motion condensed out.
        self.free = free
        self.compliance = spd_inverse(self.matrix)

    def displacement(self, wrench: ArrayLike) -> FloatArray:
        """Return the displacement screw D = K_G^-1 W for an external wrench (object frame)."""
        w = np.asarray(wrench, dtype=float)
        if w.shape != (6,):
            raise ConfigError(f'wrench must be 6 numbers, got shape {w.shape}')
        d = self.compliance @ w
        # Any nan or inf in the wrench propagates into this sum; six floats are summed faster
        # in Python than by a numpy reduction.
        if not math.isfinite(sum(d.tolist())):
            raise ConfigError('wrench must be finite')
        return d

    def contact_wrenches(self, displacement: ArrayLike) -> FloatArray:
        """Return each contact's wrench on the object in its own frame, shape (k, 6)."""
        d = finite_vector('displacement screw', displacement, 6)
        local = np.einsum('kji,j->ki', self._transforms, d)
        if self.free is not None:
            k, axis = self.free
            # The fingertip follows by u along e, so its contact deforms by D - u e, with u
            # the motion that leaves no force along e (the motor holds the grasp force).
            t = self._transforms[k]
            stiff = self.contact_stiffnesses[k]
            along = t.T @ axis
            u = float(along @ stiff @ local[k]) / float(along @ stiff @ along)
            local[k] = local[k] - u * along
        elastic = np.einsum('kij,kj->ki', self.contact_stiffnesses, local)
        wrenches = -elastic
        wrenches[:, 2] += self.preloads
        return wrenches

    def predict(self, force: ArrayLike, at: ArrayLike) -> GraspPrediction:
        """Return the forward prediction for an external force applied at a point."""
        return self.predict_wrench(force_wrench(force, at))

    def predict_wrench(self, wrench: ArrayLike) -> GraspPrediction:
        """Return the forward prediction for a full external wrench (object frame)."""
        d = self.displacement(wrench)
        local = self.contact_wrenches(d)
        world = np.einsum('kij,kj->ki', self._transforms, local)
        return GraspPrediction(d, pose_from_displacement(d), local, world)

    def inverter(self, at: ArrayLike, direction: ArrayLike | None = None,
                 max_condition: float = DEFAULT_MAX_CONDITION) -> ForceInverter:
        """Return a ForceInverter for forces at ``at`` (optionally along ``direction``)."""
        return ForceInverter(self.compliance, at, direction, max_condition)

    def infer_force(self, rotation: ArrayLike, at: ArrayLike,
                    direction: ArrayLike | None = None,
                    max_condition: float = DEFAULT_MAX_CONDITION) -> ForceEstimate:
        """Return the external force at ``at`` that explains a measured rotation (rad)."""
        return self.inverter(at, direction, max_condition).solve(rotation)

"""The hand's orientation at the goal, whole or in part: rotations from quaternions and roll-pitch-yaw, the
error of a hand orientation against a target, and that error's linearisation as rows on the angular part
of the geometric Jacobian (which the projection, the avoidance and the IK all use).

Two kinds of target (HandOrientation):
  whole  the hand frame's rotation R (3, 3) in the base frame: error = the rotation vector taking the hand's
         rotation to R (3 rows, the angular Jacobian J_w); its norm is the angle between the two.
  axis   a hand-frame axis a_h (3,) must point along a base-frame direction d (3,), rotation about it free:
         with a = R_hand a_h, error = the rotation vector taking a onto d (perpendicular to a), expressed in
         an orthonormal basis (u, v) of the plane perpendicular to a (2 rows: u^T J_w, v^T J_w), since a
         turn about a itself does not move a.

Shapes: rotations (3, 3) or (..., 3, 3); J_w (3, D) the angular rows of the Jacobian (the joints' world axes).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from atp.errors import InvalidArgumentError
from atp.robot.urdf import rpy_matrix

NEAR_ZERO = 1e-9            # a vector or quaternion this short has no direction
WHOLE, AXIS = 1, 2          # the compiled IK's modes (atp/kernels/chain.py: reach), 0 for position only


def orientation_error(current: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Rotation vector taking `current` to `target`, both (..., 3, 3), in the base frame -> (..., 3)."""
    r = target @ np.swapaxes(current, -1, -2)
    angle = np.arccos(np.clip((np.trace(r, axis1=-2, axis2=-1) - 1) / 2, -1.0, 1.0))
    axis = np.stack([r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0], r[..., 1, 0] - r[..., 0, 1]], -1)
    s = np.sin(angle)
    scale = np.where(s > 1e-9, angle / (2 * np.where(s > 1e-9, s, 1.0)), 0.5)
    out = axis * scale[..., None]
    # at pi the antisymmetric part vanishes: the axis is the eigenvector of r for eigenvalue 1
    flip = np.pi - angle < 1e-6
    if np.any(flip):
        sym = (r + np.swapaxes(r, -1, -2)) / 2 + np.eye(3)
        col = np.argmax(np.linalg.norm(sym, axis=-2), axis=-1)
        v = np.take_along_axis(sym, col[..., None, None], axis=-1)[..., 0]
        v = v / np.linalg.norm(v, axis=-1, keepdims=True)
        out = np.where(flip[..., None], v * angle[..., None], out)
    return out


def rotation_angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The angle between rotations a and b (..., 3, 3) -> (...,) rad, in [0, pi]."""
    r = b @ np.swapaxes(a, -1, -2)
    return np.arccos(np.clip((np.trace(r, axis1=-2, axis2=-1) - 1) / 2, -1.0, 1.0))


def unit(v, field: str) -> np.ndarray:
    """v (n,) as a unit vector; InvalidArgumentError naming `field` when it is not finite or has no length."""
    v = np.asarray(v, dtype=np.float64)
    n = float(np.linalg.norm(v)) if np.all(np.isfinite(v)) else np.nan
    if not n > NEAR_ZERO:
        raise InvalidArgumentError(f"{field} must be a finite non-zero vector, got {v.tolist()}", field=field)
    return v / n


def quaternion_matrix(q, field: str = "quaternion") -> np.ndarray:
    """A quaternion [x, y, z, w] (ROS order), normalised -> (3, 3) rotation."""
    q = np.asarray(q, dtype=np.float64)
    if q.shape != (4,):
        raise InvalidArgumentError(f"{field} must be 4 numbers [x, y, z, w], got shape {q.shape}", field=field)
    x, y, z, w = unit(q, field)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def matrix_quaternion(r: np.ndarray) -> np.ndarray:
    """(3, 3) rotation -> quaternion [x, y, z, w] with w >= 0."""
    m = np.asarray(r, dtype=np.float64)
    t = np.trace(m)
    if t > 0:
        s = 2.0 * np.sqrt(t + 1.0)
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
    else:
        i = int(np.argmax(np.diag(m)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + m[i, i] - m[j, j] - m[k, k])
        q = [0.0, 0.0, 0.0, (m[k, j] - m[j, k]) / s]
        q[i], q[j], q[k] = 0.25 * s, (m[j, i] + m[i, j]) / s, (m[k, i] + m[i, k]) / s
    q = np.array(q)
    return -q if q[3] < 0 else q


def rpy_rotation(rpy, field: str = "rpy") -> np.ndarray:
    """[roll, pitch, yaw] about the fixed axes x, y, z (as URDF) -> (3, 3)."""
    v = np.asarray(rpy, dtype=np.float64)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise InvalidArgumentError(f"{field} must be 3 finite angles [roll, pitch, yaw] (rad)", field=field)
    return rpy_matrix(v)


def perpendicular_basis(a: np.ndarray) -> np.ndarray:
    """Two unit vectors (2, 3) perpendicular to the unit vector a (3,) and to each other."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(a, helper)
    u /= np.linalg.norm(u)
    return np.stack([u, np.cross(a, u)])


def axis_error(rot: np.ndarray, axis_hand: np.ndarray, direction: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """The hand's rotation rot (3, 3), its axis axis_hand (3,, unit, hand frame), the wanted direction (3,,
    unit, base frame) -> (the angle between them (rad), the rotation vector taking the axis onto the
    direction (3,), perpendicular to the axis, and the basis (2, 3) of the plane perpendicular to the axis)."""
    a = rot @ axis_hand
    basis = perpendicular_basis(a)
    cross = np.cross(a, direction)
    s, c = float(np.linalg.norm(cross)), float(np.clip(a @ direction, -1.0, 1.0))
    angle = float(np.arctan2(s, c))
    if s > 0.0:
        e = cross * (angle / s)
    else:
        e = basis[0] * angle          # aligned (angle 0) or exactly opposite: any perpendicular turn by pi
    return angle, e, basis


@dataclass(frozen=True)
class HandOrientation:
    """A target for the hand's final orientation: whole (rotation (3, 3)) or an axis (axis (3,) hand frame,
    along direction (3,) base frame, rotation about it free), met within tolerance_rad."""

    tolerance_rad: float
    rotation: np.ndarray | None = None
    axis: np.ndarray | None = None
    direction: np.ndarray | None = None

    @property
    def mode(self) -> int:
        return WHOLE if self.rotation is not None else AXIS

    @property
    def rows(self) -> int:
        return 3 if self.rotation is not None else 2

    def error_rad(self, rot: np.ndarray) -> float:
        """The angle (rad) between the hand rotation rot (3, 3) and this target."""
        if self.rotation is not None:
            return float(rotation_angle(rot, self.rotation))
        return axis_error(rot, self.axis, self.direction)[0]

    def linearised(self, rot: np.ndarray, jac_w: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        """At the hand rotation rot (3, 3), with the angular Jacobian jac_w (3, D) -> (rows (R, D), residual
        (R,), the angle (rad)): rows . dq = residual moves the hand onto the target to first order."""
        if self.rotation is not None:
            e = orientation_error(rot, self.rotation)
            return jac_w, e, float(np.linalg.norm(e))
        angle, e, basis = axis_error(rot, self.axis, self.direction)
        return basis @ jac_w, basis @ e, angle

    def kernel_target(self) -> tuple[int, np.ndarray]:
        """(mode, target (3, 3)) for the compiled IK: the rotation, or the rows [axis, direction, 0]."""
        if self.rotation is not None:
            return WHOLE, np.ascontiguousarray(self.rotation, dtype=np.float64)
        return AXIS, np.stack([self.axis, self.direction, np.zeros(3)]).astype(np.float64)

    def to_dict(self) -> dict:
        """The wire's form: {"quaternion": [x, y, z, w], "tolerance_rad"} or {"axis", "direction", "tolerance_rad"}."""
        if self.rotation is not None:
            return {"quaternion": matrix_quaternion(self.rotation).tolist(), "tolerance_rad": self.tolerance_rad}
        return {"axis": self.axis.tolist(), "direction": self.direction.tolist(), "tolerance_rad": self.tolerance_rad}

    @classmethod
    def from_dict(cls, d: dict, field: str = "goal_orientation") -> "HandOrientation":
        """to_dict's form back (a quaternion, or an axis and a direction; tolerance_rad optional, default 0)."""
        if not isinstance(d, dict):
            raise InvalidArgumentError(f"{field} must be an object", field=field)
        tol = d.get("tolerance_rad", 0.0)
        if not isinstance(tol, (int, float)) or not np.isfinite(tol) or tol < 0:
            raise InvalidArgumentError(f"{field}.tolerance_rad must be a number >= 0", field=f"{field}.tolerance_rad")
        if "quaternion" in d:
            return cls(float(tol), rotation=quaternion_matrix(d["quaternion"], f"{field}.quaternion"))
        if "axis" in d and "direction" in d:
            return cls(float(tol), axis=unit(d["axis"], f"{field}.axis"), direction=unit(d["direction"], f"{field}.direction"))
        raise InvalidArgumentError(f"{field} needs a quaternion, or an axis and a direction", field=field)

    def aligned(self, rot: np.ndarray) -> np.ndarray:
        """The whole rotation (3, 3) nearest to rot that meets this target: the target itself, or rot turned
        by the smallest rotation that takes its axis onto the direction."""
        if self.rotation is not None:
            return self.rotation
        _, e, _ = axis_error(rot, self.axis, self.direction)
        angle = float(np.linalg.norm(e))
        if angle < NEAR_ZERO:
            return rot
        k = e / angle
        kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        turn = np.eye(3) + np.sin(angle) * kx + (1 - np.cos(angle)) * kx @ kx
        return turn @ rot

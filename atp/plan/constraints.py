"""The constraints a plan is held to, and their linearisation at a trajectory: the rows of the covariant
projection (atp/plan/projection.py) and of the collision-free projection (atp/plan/avoidance.py).

Every constraint here is a linear functional of one waypoint once linearised: "at waypoint t, w . dq_t = r"
(the goal: three rows of the end-effector Jacobian at t = T-1; a held orientation: the angular rows; a
joint-space via point: unit rows; an end-effector via point: the Jacobian at its waypoint; an active joint
limit: a unit row pinning that joint at that waypoint to the bound).

Shapes: xi (T, D) or (B, T, D) rad; goal (3,) m; start (B, D) rad; rows t (R,), w (R, D), resid (R,).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline

from atp.constants import (GOAL_TOLERANCE_M, JOINT_LIMIT_MARGIN_RAD, VIA_JOINT_TOLERANCE_RAD,
                           VIA_POINT_TOLERANCE_M)
from atp.errors import InvalidArgumentError
from atp.plan.obstacles import DEFAULT_CLEARANCE_M
from atp.robot.kinematics import Robot
from atp.robot.orientation import HandOrientation, quaternion_matrix, rpy_rotation, unit

PSEUDO_INVERSE_DAMPING = 1e-4       # damped least squares near singularities, (m or rad)
ORIENTATION_TOLERANCE_RAD = 1e-3    # hold_orientation, and goal_orientation by default: the angle between
AXIS_TOLERANCE_RAD = 1e-2           # goal_axis by default: the angle between the hand's axis and the direction
MAX_ORIENTATION_TOLERANCE_RAD = 0.5
START_VELOCITY_REACH = 0.3          # a start velocity bends the first 30 % of the trajectory
MAX_START_PHASE = 0.98              # the last part of a motion a plan may go on from (its last 2 %)
DEFAULT_MAX_ITERATIONS = 30

# A via point resolved against a trajectory of T waypoints: (waypoint t, "joints" | "position",
# target (D,) rad or (3,) m, tolerance rad or m).
Via = tuple[int, str, np.ndarray, float]


@dataclass(frozen=True)
class ViaPoint:
    """A via point at waypoint `index` (or phase in [0, 1], rounded to the nearest waypoint).

    Exactly one of joints (D,) rad or position (3,) m; tolerance in rad or m."""

    index: int | None = None
    phase: float | None = None
    joints: tuple[float, ...] | None = None
    position: tuple[float, float, float] | None = None
    tolerance: float | None = None

    def waypoint(self, num_waypoints: int) -> int:
        if (self.index is None) == (self.phase is None):
            raise InvalidArgumentError("a via point needs exactly one of index or phase", field="via_points")
        if self.index is not None:
            if not 0 < self.index < num_waypoints:
                raise InvalidArgumentError(f"via point index {self.index} outside 1..{num_waypoints - 1}",
                                           field="via_points.index")
            return int(self.index)
        if not 0.0 <= self.phase <= 1.0:
            raise InvalidArgumentError(f"via point phase {self.phase} outside [0, 1]", field="via_points.phase")
        return max(1, int(round(self.phase * (num_waypoints - 1))))

    @property
    def kind(self) -> str:
        if (self.joints is None) == (self.position is None):
            raise InvalidArgumentError("a via point needs exactly one of joints or position", field="via_points")
        return "joints" if self.joints is not None else "position"

    def tol(self) -> float:
        if self.tolerance is not None:
            return float(self.tolerance)
        return VIA_JOINT_TOLERANCE_RAD if self.kind == "joints" else VIA_POINT_TOLERANCE_M


def _tolerance(value: float, field: str) -> float:
    if not (isinstance(value, (int, float)) and np.isfinite(value) and 0 < value <= MAX_ORIENTATION_TOLERANCE_RAD):
        raise InvalidArgumentError(f"{field} must be in (0, {MAX_ORIENTATION_TOLERANCE_RAD}] rad, got {value!r}",
                                   field=field)
    return float(value)


@dataclass(frozen=True)
class GoalOrientation:
    """The hand's (the model's ee_link frame's) orientation at the end, in the base frame: rotation as 3
    rows of 3; met when the angle between the two is below tolerance_rad. from_quaternion / from_rpy make
    one from a quaternion [x, y, z, w] (normalised) or roll-pitch-yaw about fixed axes (as URDF)."""

    rotation: tuple[tuple[float, float, float], ...]
    tolerance_rad: float = ORIENTATION_TOLERANCE_RAD

    def __post_init__(self):
        r = np.asarray(self.rotation, dtype=np.float64)
        if r.shape != (3, 3) or not np.all(np.isfinite(r)) or not np.allclose(r @ r.T, np.eye(3), atol=1e-6) \
                or np.linalg.det(r) < 0:
            raise InvalidArgumentError("goal_orientation must be a rotation", field="constraints.goal_orientation")
        _tolerance(self.tolerance_rad, "constraints.goal_orientation.tolerance_rad")

    @classmethod
    def from_quaternion(cls, q, tolerance_rad: float = ORIENTATION_TOLERANCE_RAD) -> "GoalOrientation":
        r = quaternion_matrix(q, field="constraints.goal_orientation.quaternion")
        return cls(tuple(map(tuple, r.tolist())), tolerance_rad)

    @classmethod
    def from_rpy(cls, rpy, tolerance_rad: float = ORIENTATION_TOLERANCE_RAD) -> "GoalOrientation":
        r = rpy_rotation(rpy, field="constraints.goal_orientation.rpy")
        return cls(tuple(map(tuple, r.tolist())), tolerance_rad)

    @property
    def matrix(self) -> np.ndarray:
        return np.asarray(self.rotation, dtype=np.float64)


@dataclass(frozen=True)
class GoalAxis:
    """At the end the hand-frame axis (3,) points along the base-frame direction (3,), rotation about it free;
    met when the angle between them is below tolerance_rad. Both are normalised."""

    axis: tuple[float, float, float]
    direction: tuple[float, float, float]
    tolerance_rad: float = AXIS_TOLERANCE_RAD

    def __post_init__(self):
        object.__setattr__(self, "axis", tuple(unit(self.axis, "constraints.goal_axis.axis").tolist()))
        object.__setattr__(self, "direction", tuple(unit(self.direction, "constraints.goal_axis.direction").tolist()))
        _tolerance(self.tolerance_rad, "constraints.goal_axis.tolerance_rad")


@dataclass(frozen=True)
class Constraints:
    """What one trajectory must satisfy besides its goal. start: (D,) rad or None (keep the decoded start);
    the hand's final orientation: hold_orientation (the decoder's own), goal_orientation (whole) or goal_axis
    (an axis along a direction), at most one of them; obstacles (atp.plan.obstacles.Obstacle, base frame):
    every part of the arm stays clearance_m (m) away from each over the whole motion (atp/plan/avoidance.py)."""

    start: tuple[float, ...] | None = None
    via_points: tuple[ViaPoint, ...] = ()
    joint_limits: bool = True
    hold_orientation: bool = False
    obstacles: tuple = ()
    clearance_m: float = DEFAULT_CLEARANCE_M
    goal_orientation: GoalOrientation | None = None
    goal_axis: GoalAxis | None = None
    start_velocity: tuple[float, ...] | None = None     # (D,) rad/s at the start; needs start
    start_phase: float | None = None    # in [0, 1): the plan goes on with the taught motion from there; needs start

    def __post_init__(self):
        if self.start_velocity is not None and self.start is None:
            raise InvalidArgumentError("start_velocity needs constraints.start: the moving state's position",
                                       field="constraints.start_velocity")
        if self.start_phase is not None:
            if self.start is None:
                raise InvalidArgumentError("start_phase needs constraints.start: where the motion is at that phase",
                                           field="constraints.start_phase")
            if not (isinstance(self.start_phase, (int, float)) and np.isfinite(self.start_phase)
                    and 0.0 <= self.start_phase <= MAX_START_PHASE):
                raise InvalidArgumentError(f"start_phase must be in [0, {MAX_START_PHASE}], got {self.start_phase!r}",
                                           field="constraints.start_phase")
        if self.goal_orientation is not None and self.goal_axis is not None:
            raise InvalidArgumentError("goal_orientation and goal_axis cannot both be given: the axis is part of the "
                                       "orientation", field="constraints.goal_axis")
        if self.hold_orientation and (self.goal_orientation is not None or self.goal_axis is not None):
            raise InvalidArgumentError("hold_orientation keeps the decoder's own orientation: it cannot be given "
                                       "with goal_orientation or goal_axis", field="constraints.hold_orientation")

    @property
    def orientation_field(self) -> str | None:
        """The request field of the orientation constraint, if there is one."""
        if self.goal_orientation is not None:
            return "constraints.goal_orientation"
        if self.goal_axis is not None:
            return "constraints.goal_axis"
        return "constraints.hold_orientation" if self.hold_orientation else None


def hand_orientation(cons: Constraints, decoded_rotation: np.ndarray | None) -> HandOrientation | None:
    """The orientation target of one item: its goal_orientation or goal_axis, or with hold_orientation the
    decoded trajectory's own final rotation decoded_rotation (3, 3); None without one."""
    if cons.goal_orientation is not None:
        return HandOrientation(cons.goal_orientation.tolerance_rad, rotation=cons.goal_orientation.matrix)
    if cons.goal_axis is not None:
        return HandOrientation(cons.goal_axis.tolerance_rad, axis=np.asarray(cons.goal_axis.axis),
                               direction=np.asarray(cons.goal_axis.direction))
    if cons.hold_orientation:
        return HandOrientation(ORIENTATION_TOLERANCE_RAD, rotation=np.asarray(decoded_rotation, dtype=np.float64))
    return None


@dataclass(frozen=True)
class ProjectionConfig:
    goal_tolerance_m: float = GOAL_TOLERANCE_M
    max_iterations: int = DEFAULT_MAX_ITERATIONS
    joint_limit_margin_rad: float = JOINT_LIMIT_MARGIN_RAD

    def __post_init__(self):
        if not self.goal_tolerance_m > 0:
            raise InvalidArgumentError("goal_tolerance_m must be > 0", field="goal_tolerance_m")
        if self.max_iterations < 1:
            raise InvalidArgumentError("max_iterations must be >= 1", field="max_iterations")


def start_shape(num_waypoints: int) -> np.ndarray:
    """How a change of the start spreads: 1 at t = 0, falling linearly to 0 at the goal. (T,)."""
    return np.linspace(1.0, 0.0, num_waypoints)


def apply_start(xi: np.ndarray, start: np.ndarray) -> np.ndarray:
    """Move the start of xi (B, T, D) to start (B, D), spreading the change smoothly; the goal stays."""
    shape = start_shape(xi.shape[1])
    return xi + shape[None, :, None] * (start - xi[:, 0])[:, None, :]

def from_phase(xi: np.ndarray, phase: np.ndarray) -> np.ndarray:
    """The part of each trajectory from its phase (B,) in [0, 1) to its end, resampled to the same T waypoints
    by a cubic spline over phase (T equally spaced phases); phase 0 leaves it as it is. xi (B, T, D)."""
    t = xi.shape[1]
    grid = np.linspace(0.0, 1.0, t)
    out = xi.copy()
    for b, s in enumerate(np.asarray(phase, dtype=np.float64)):
        if s > 0.0:
            out[b] = CubicSpline(grid, xi[b], axis=0)(s + (1.0 - s) * grid)
    return out


def start_velocity_shape(num_waypoints: int) -> np.ndarray:
    """How a start velocity bends the start of a trajectory, per segment of it: s_t = t (1 - t/K)^2 up to
    K = START_VELOCITY_REACH of the waypoints, 0 after; s_0 = 0 and its slope at the start is one segment
    per segment, so xi + s v h leaves the start at the velocity v (h the segment duration). (T,)."""
    k = max(2, int(round(START_VELOCITY_REACH * (num_waypoints - 1))))
    t = np.arange(num_waypoints, dtype=np.float64)
    return np.where(t < k, t * (1 - t / k) ** 2, 0.0)


def apply_start_velocity(xi: np.ndarray, velocity: np.ndarray, segment_s: float) -> np.ndarray:
    """xi (B, T, D) bent to leave its start at velocity (B, D) rad/s, segment_s the segment duration (s):
    the decoded motion taken up from a moving state; start and goal stay."""
    shape = start_velocity_shape(xi.shape[1])
    return xi + shape[None, :, None] * (np.asarray(velocity) * segment_s)[:, None, :]


def resolve_vias(constraints: Constraints, num_waypoints: int) -> list[Via]:
    """The via points of one item as (t, kind, target, tolerance) for a trajectory of num_waypoints."""
    out = []
    for v in constraints.via_points:
        target = np.asarray(v.joints if v.kind == "joints" else v.position, dtype=np.float64)
        out.append((v.waypoint(num_waypoints), v.kind, target, v.tol()))
    return out


def limit_rows(xi: np.ndarray, lower: np.ndarray, upper: np.ndarray, margin: float):
    """Rows that push each limit violation back inside: for every run of consecutive waypoints past a
    limit (less the margin) of one joint, its worst waypoint is pinned at the bound. The covariant
    update then lowers the whole hump as one smooth tent rather than flattening it into a plateau;
    the next iteration catches any neighbour still outside. -> (t (R,), d (R,), residual (R,))."""
    lo, hi = lower + margin, upper - margin
    rows_t, rows_d, rows_r = [], [], []
    for bound, excess in ((hi, xi[1:] - hi), (lo, lo - xi[1:])):
        outside = excess > 0
        if not outside.any():
            continue
        for d in np.nonzero(outside.any(axis=0))[0]:
            col = outside[:, d]
            edges = np.flatnonzero(np.diff(np.concatenate([[0], col.astype(np.int8), [0]])))
            for start, stop in zip(edges[::2], edges[1::2]):
                t = start + int(np.argmax(excess[start:stop, d]))
                rows_t.append(t + 1)
                rows_d.append(d)
                rows_r.append(bound[d] - xi[t + 1, d])
    return np.array(rows_t, dtype=int), np.array(rows_d, dtype=int), np.array(rows_r, dtype=np.float64)


def violations(xi: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """Largest limit violation of each trajectory, (B, T, D) -> (B,) rad (0 when inside)."""
    return np.maximum(np.maximum((lower - xi).max(axis=(1, 2)), (xi - upper).max(axis=(1, 2))), 0.0)


@dataclass
class Rows:
    """The linearised constraints of one trajectory at its current value: row a is
    `w[a] . dxi_{t[a]} = resid[a]`; t (R,) waypoints, w (R, D), resid (R,). ok: every constraint within
    its tolerance; goal error (m), via point errors (m or rad), within the joint limits, the angle to the
    orientation target (rad; None without one)."""

    ok: bool
    t: np.ndarray
    w: np.ndarray
    resid: np.ndarray
    goal_error_m: float
    via_errors: list[float]
    within_limits: bool
    orientation_error_rad: float | None = None


def constraint_rows(robot: Robot, xi: np.ndarray, goal: np.ndarray, cons: Constraints,
                    orientation: HandOrientation | None, vias: list, goal_tolerance_m: float,
                    joint_limit_margin_rad: float, eye: np.ndarray) -> Rows:
    """Goal, the hand's final orientation (hand_orientation's target, or None), via points (t, kind, target,
    tol) and the active joint limits of xi (T, D) as rows (shared by the general path and atp/plan/avoidance.py)."""
    t_count, dof = xi.shape
    pts = sorted({t_count - 1, *[v[0] for v in vias if v[1] == "position"]})
    poses, jacs = robot.fk_and_jacobian(xi[pts])
    at = {t: (poses[i], jacs[i]) for i, t in enumerate(pts)}
    pose_t, jac_t = at[t_count - 1]
    dx = goal - pose_t[:3, 3]
    goal_err = float(np.linalg.norm(dx))
    rows_t, rows_w, resid = [np.full(3, t_count - 1)], [jac_t[:3]], [dx]
    ok = goal_err < goal_tolerance_m
    orientation_err = None
    if orientation is not None:
        w, r, orientation_err = orientation.linearised(pose_t[:3, :3], jac_t[3:])
        rows_t.append(np.full(len(r), t_count - 1))
        rows_w.append(w)
        resid.append(r)
        ok &= bool(orientation_err < orientation.tolerance_rad)
    via_err = []
    for t, kind, target, tol in vias:
        if kind == "joints":
            e = target - xi[t]
            rows_t.append(np.full(dof, t))
            rows_w.append(eye)
            via_err.append(float(np.abs(e).max()))
        else:
            e = target - at[t][0][:3, 3]
            rows_t.append(np.full(3, t))
            rows_w.append(at[t][1][:3])
            via_err.append(float(np.linalg.norm(e)))
        resid.append(e)
        ok &= via_err[-1] < tol
    within_limits = True
    if cons.joint_limits:
        lt, ld, lr = limit_rows(xi, robot.lower, robot.upper, joint_limit_margin_rad)
        within_limits = bool(violations(xi[None], robot.lower, robot.upper)[0] == 0.0)
        ok &= within_limits
        rows_t.append(lt)
        rows_w.append(eye[ld])
        resid.append(lr)
    return Rows(bool(ok), np.concatenate(rows_t).astype(int), np.concatenate(rows_w), np.concatenate(resid),
                goal_err, via_err, within_limits, orientation_err)


def via_error(robot: Robot, xi: np.ndarray, via) -> float:
    t, kind, target, _ = via
    if kind == "joints":
        return float(np.abs(target - xi[t]).max())
    return float(np.linalg.norm(target - robot.fk(xi[t])))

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

from atp.constants import (GOAL_TOLERANCE_M, JOINT_LIMIT_MARGIN_RAD, VIA_JOINT_TOLERANCE_RAD,
                           VIA_POINT_TOLERANCE_M)
from atp.errors import InvalidArgumentError
from atp.plan.obstacles import DEFAULT_CLEARANCE_M
from atp.robot.ik import orientation_error
from atp.robot.kinematics import Robot

PSEUDO_INVERSE_DAMPING = 1e-4       # damped least squares near singularities, (m or rad)
ORIENTATION_TOLERANCE_RAD = 1e-3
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


@dataclass(frozen=True)
class Constraints:
    """What one trajectory must satisfy besides its goal. start: (D,) rad or None (keep the decoded start);
    obstacles (atp.plan.obstacles.Obstacle, base frame): every part of the arm stays clearance_m (m) away from
    each over the whole motion (atp/plan/avoidance.py)."""

    start: tuple[float, ...] | None = None
    via_points: tuple[ViaPoint, ...] = ()
    joint_limits: bool = True
    hold_orientation: bool = False
    obstacles: tuple = ()
    clearance_m: float = DEFAULT_CLEARANCE_M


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
    its tolerance; goal error (m), via point errors (m or rad), within the joint limits."""

    ok: bool
    t: np.ndarray
    w: np.ndarray
    resid: np.ndarray
    goal_error_m: float
    via_errors: list[float]
    within_limits: bool


def constraint_rows(robot: Robot, xi: np.ndarray, goal: np.ndarray, cons: Constraints, target_rot: np.ndarray | None,
                    vias: list, goal_tolerance_m: float, joint_limit_margin_rad: float, eye: np.ndarray) -> Rows:
    """Goal, held orientation (target_rot (3, 3) or None), via points (t, kind, target, tol) and the active
    joint limits of xi (T, D) as rows (shared by the general path and atp/plan/avoidance.py)."""
    t_count, dof = xi.shape
    pts = sorted({t_count - 1, *[v[0] for v in vias if v[1] == "position"]})
    poses, jacs = robot.fk_and_jacobian(xi[pts])
    at = {t: (poses[i], jacs[i]) for i, t in enumerate(pts)}
    pose_t, jac_t = at[t_count - 1]
    dx = goal - pose_t[:3, 3]
    goal_err = float(np.linalg.norm(dx))
    rows_t, rows_w, resid = [np.full(3, t_count - 1)], [jac_t[:3]], [dx]
    ok = goal_err < goal_tolerance_m
    if target_rot is not None:
        dr = orientation_error(pose_t[:3, :3], target_rot)
        rows_t.append(np.full(3, t_count - 1))
        rows_w.append(jac_t[3:])
        resid.append(dr)
        ok &= bool(np.linalg.norm(dr) < ORIENTATION_TOLERANCE_RAD)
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
                goal_err, via_err, within_limits)


def via_error(robot: Robot, xi: np.ndarray, via) -> float:
    t, kind, target, _ = via
    if kind == "joints":
        return float(np.abs(target - xi[t]).max())
    return float(np.linalg.norm(target - robot.fk(xi[t])))

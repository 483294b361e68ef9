"""Projection of decoded trajectories onto the constraint set: CHOMP-style covariant updates.

Every constraint here is a linear functional of one waypoint once linearised: "at waypoint t, w . dq_t
= r" (the goal: three rows of the end-effector Jacobian at t = T-1; a held orientation: the angular
rows; a joint-space via point: unit rows; an end-effector via point: the Jacobian at its waypoint; an
active joint limit: a unit row pinning that joint at that waypoint to the bound). One update is the
smallest change in the M-norm (the paper's metric, start held fixed) that satisfies all of them:

    dxi = A^-1 C^T (C A^-1 C^T)^-1 r,      A = K (x) I_D,  K = M without its fixed start row/column

so every correction is a combination of columns of K^-1, smooth "tents" over the whole trajectory,
never a change of single waypoints. With the goal alone this is the paper's update
xi <- xi + alpha M^-1 [0, ..., 0, J^+ dx] with the step alpha that moves q_T by exactly J^+ dx.
Iterated (Gauss-Newton) until the goal is within tolerance.

Shapes: xi (B, T, D) rad; goal (B, 3) m; start (B, D) rad.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from atp.constants import (GOAL_TOLERANCE_M, JOINT_LIMIT_MARGIN_RAD, VIA_JOINT_TOLERANCE_RAD,
                           VIA_POINT_TOLERANCE_M)
from atp.errors import InfeasibleConstraintsError, InvalidArgumentError, UnreachableGoalError
from atp.robot.ik import orientation_error
from atp.robot.kinematics import Robot
from atp.metric import metric
from atp.plan.obstacles import DEFAULT_CLEARANCE_M

PSEUDO_INVERSE_DAMPING = 1e-4       # damped least squares near singularities, (m or rad)
ORIENTATION_TOLERANCE_RAD = 1e-3
DEFAULT_MAX_ITERATIONS = 30
# Once below the tolerance, iterate on to this fraction of it: Gauss-Newton converges quadratically,
# so the one or two extra iterations (~50 us each) take the error from ~1e-5 m to ~1e-14 m, as
# precise as a general constrained optimizer gets.
REFINE_FACTOR = 1e-8
# With obstacles the trajectory goes on to atp.plan.avoidance, which takes the goal on itself (goal rows and a
# goal step on every iteration; its plan is accepted below the tolerance): the projection before it stops
# once within the tolerance. 1e-3 of it (1e-7 m) had saved one Gauss-Newton iteration (~0.1 ms) in many
# plans against 1e-8 (per scene 0.98x, the same plans); the tolerance itself another (bench.avoidance_variants,
# 4 rounds, seeds 0-3, against 1e-3: per scene 0.975-0.99x, p50 0, +2, -4, -5 %, the same refusals,
# sampled plans +1, -2, -2, -1, decoded ones +1, +1, 0, +2: other plans, from a start ~1e-5 m off the goal).
AVOIDANCE_REFINE_FACTOR = 1.0
MAX_STEP_RAD = 0.2                  # largest joint change of one general-path iteration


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


@dataclass
class ProjectionResult:
    """One projected trajectory. positions (T, D) rad; errors in m (goal, position via points) or rad."""

    positions: np.ndarray
    goal_error_m: float
    raw_goal_error_m: float
    via_errors: list[float] = field(default_factory=list)
    raw_via_errors: list[float] = field(default_factory=list)
    iterations: int = 0
    converged: bool = False
    limits_ok: bool = True
    seconds: float = 0.0
    error: Exception | None = None
    min_clearance_m: float | None = None    # with obstacles: the certified smallest distance to any (m)
    avoidance_iterations: int = 0
    # with obstacles: what the collision-free trajectory started from (atp.plan.avoidance.TRACK_KINDS): "decoded"
    # (this trajectory, bent around), "other_final_posture", "restart" (smooth noise around it), "sampled"
    avoidance_start: str | None = None

    @property
    def success(self) -> bool:
        return self.converged and self.error is None


def start_shape(num_waypoints: int) -> np.ndarray:
    """How a change of the start spreads: 1 at t = 0, falling linearly to 0 at the goal. (T,)."""
    return np.linspace(1.0, 0.0, num_waypoints)


def apply_start(xi: np.ndarray, start: np.ndarray) -> np.ndarray:
    """Move the start of xi (B, T, D) to start (B, D), spreading the change smoothly; the goal stays."""
    shape = start_shape(xi.shape[1])
    return xi + shape[None, :, None] * (start - xi[:, 0])[:, None, :]


def _solve_rows(kinv: np.ndarray, rows_t: np.ndarray, rows_w: np.ndarray, resid: np.ndarray) -> np.ndarray:
    """Smallest-M-norm change meeting rows (t_a, w_a) . dxi = r_a. rows_t (R,), rows_w (R, D), resid (R,)
    -> dxi (T, D)."""
    gram = kinv[np.ix_(rows_t, rows_t)] * (rows_w @ rows_w.T)
    gram[np.diag_indices_from(gram)] += PSEUDO_INVERSE_DAMPING**2
    lam = np.linalg.solve(gram, resid)
    return kinv[:, rows_t] @ (lam[:, None] * rows_w)


def _limit_rows(xi: np.ndarray, lower: np.ndarray, upper: np.ndarray, margin: float):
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


def _violations(xi: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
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
        lt, ld, lr = _limit_rows(xi, robot.lower, robot.upper, joint_limit_margin_rad)
        within_limits = bool(_violations(xi[None], robot.lower, robot.upper)[0] == 0.0)
        ok &= within_limits
        rows_t.append(lt)
        rows_w.append(eye[ld])
        resid.append(lr)
    return Rows(bool(ok), np.concatenate(rows_t).astype(int), np.concatenate(rows_w), np.concatenate(resid),
                goal_err, via_err, within_limits)


def _project_general(robot: Robot, xi: np.ndarray, goal: np.ndarray, cons: Constraints, cfg: ProjectionConfig,
                     vias: list[tuple[int, str, np.ndarray, float]]) -> tuple[np.ndarray, int, bool, list[float]]:
    """Projection of one trajectory (T, D) with every kind of constraint. Returns (xi, iterations,
    converged, via errors)."""
    t_count, dof = xi.shape
    kinv = metric(t_count).m_pinv   # K^-1 with the fixed start's row and column zero
    target_rot = robot.fk_pose(xi[-1])[:3, :3] if cons.hold_orientation else None
    eye = np.eye(dof)
    best, best_err = xi.copy(), np.inf
    via_err = []
    for it in range(cfg.max_iterations + 1):
        rows = constraint_rows(robot, xi, goal, cons, target_rot, vias, cfg.goal_tolerance_m,
                               cfg.joint_limit_margin_rad, eye)
        ok, goal_err, via_err, within_limits = rows.ok, rows.goal_error_m, rows.via_errors, rows.within_limits
        score = goal_err + sum(via_err)
        if score < best_err and within_limits:
            best, best_err = xi.copy(), score
        if ok:
            return xi, it, True, via_err
        if it == cfg.max_iterations:
            break
        step = _solve_rows(kinv, rows.t, rows.w, rows.resid)
        # A trust region: far from the constraints, a full Gauss-Newton step overshoots.
        biggest = np.abs(step).max()
        if biggest > MAX_STEP_RAD:
            step *= MAX_STEP_RAD / biggest
        xi = xi + step
    return best, cfg.max_iterations, False, via_err


def _project_goal_batch(robot: Robot, xi: np.ndarray, goal: np.ndarray, cfg: ProjectionConfig,
                        active: np.ndarray, refine: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Goal-only covariant projection of the active items of the batch at once (the common case).

    xi (B, T, D) is updated in place; goal (B, 3). An item leaves the loop once its error is below
    its refinement target, refine (B,) times the tolerance. Returns (xi, iterations (B,), raw goal
    error (B,), final goal error (B,)); the errors of inactive items are NaN.
    """
    b, t_count, dof = xi.shape
    ramp = metric(t_count).goal_ramp()
    ramp = ramp / ramp[-1]        # alpha such that q_T moves by exactly the J^+ step
    iters = np.zeros(b, dtype=int)
    raw = np.full(b, np.nan)
    final = np.full(b, np.nan)
    todo = np.nonzero(active)[0]
    lam2 = PSEUDO_INVERSE_DAMPING**2
    target = cfg.goal_tolerance_m * np.asarray(refine, dtype=np.float64)
    for it in range(cfg.max_iterations + 1):
        if len(todo) == 0:
            break
        poses, jacs = robot.fk_and_jacobian(xi[todo, -1])
        dx = goal[todo] - poses[:, :3, 3]
        err = np.sqrt(np.einsum("bi,bi->b", dx, dx))
        if it == 0:
            raw[todo] = err
        final[todo] = err
        moving = err >= target[todo]
        if it == cfg.max_iterations or not moving.any():
            break
        todo, dx, jp = todo[moving], dx[moving], jacs[moving, :3]
        jjt = jp @ np.swapaxes(jp, 1, 2)
        jjt[:, [0, 1, 2], [0, 1, 2]] += lam2
        dq = np.einsum("bji,bj->bi", jp, np.linalg.solve(jjt, dx[..., None])[..., 0])
        xi[todo] += ramp[None, :, None] * dq[:, None, :]
        iters[todo] += 1
    return xi, iters, raw, final


def project(robot: Robot, xi: np.ndarray, goal: np.ndarray, constraints: list[Constraints] | Constraints | None = None,
            config: ProjectionConfig | None = None) -> list[ProjectionResult]:
    """Project a batch of decoded trajectories xi (B, T, D) onto their goals (B, 3) and constraints.

    Never raises for one item's failure: an item that cannot be met carries `error`
    (UnreachableGoalError or InfeasibleConstraintsError with the best distance achieved).
    """
    t0 = time.perf_counter()
    cfg = config or ProjectionConfig()
    xi = np.array(xi, dtype=np.float64)
    goal = np.asarray(goal, dtype=np.float64)
    if xi.ndim != 3 or xi.shape[2] != robot.dof:
        raise InvalidArgumentError(f"xi: expected (B, T, {robot.dof}), got {xi.shape}", field="xi")
    b, t_count, _ = xi.shape
    if goal.shape != (b, 3):
        raise InvalidArgumentError(f"goal: expected ({b}, 3), got {goal.shape}", field="goal")
    if constraints is None or isinstance(constraints, Constraints):
        constraints = [constraints or Constraints()] * b
    if len(constraints) != b:
        raise InvalidArgumentError(f"constraints: expected {b}, got {len(constraints)}", field="constraints")

    starts = [c.start for c in constraints]
    has_start = np.array([s is not None for s in starts])
    if has_start.any():
        s = np.array([s if s is not None else xi[i, 0] for i, s in enumerate(starts)], dtype=np.float64)
        xi = apply_start(xi, s)

    vias = []
    for c in constraints:
        item = []
        for v in c.via_points:
            target = np.asarray(v.joints if v.kind == "joints" else v.position, dtype=np.float64)
            item.append((v.waypoint(t_count), v.kind, target, v.tol()))
        vias.append(item)
    raw_via = [[_via_error(robot, xi[i], v) for v in vias[i]] for i in range(b)]

    simple = np.array([not vias[i] and not constraints[i].hold_orientation for i in range(b)])
    original = xi.copy()
    refine = np.array([AVOIDANCE_REFINE_FACTOR if c.obstacles else REFINE_FACTOR for c in constraints])
    xi, iters, raw_goal_err, goal_err = _project_goal_batch(robot, xi, goal, cfg, simple, refine)
    converged = goal_err < cfg.goal_tolerance_m
    via_errs: list[list[float]] = [[] for _ in range(b)]
    limits_on = np.array([c.joint_limits for c in constraints])
    viol = _violations(xi, robot.lower, robot.upper)
    for i in np.nonzero(~simple | (limits_on & (viol > 0)))[0]:
        # The general path starts again from the decoded trajectory (with its start applied) so that
        # the limits shape the whole correction, not a patch on top of the goal-only one.
        out, it, conv, verr = _project_general(robot, original[i], goal[i], constraints[i], cfg, vias[i])
        xi[i], iters[i], converged[i], via_errs[i] = out, it, conv, verr
        goal_err[i] = np.linalg.norm(robot.fk(out[-1]) - goal[i])
        if np.isnan(raw_goal_err[i]):
            raw_goal_err[i] = np.linalg.norm(robot.fk(original[i, -1]) - goal[i])
        viol[i] = _violations(out[None], robot.lower, robot.upper)[0]
    errors: list[Exception | None] = [None] * b
    clearances: list[float | None] = [None] * b
    avoid_iters = np.zeros(b, dtype=int)
    avoid_start: list[str | None] = [None] * b
    with_obstacles = [i for i in range(b) if constraints[i].obstacles and converged[i]]
    if with_obstacles:
        # Imported here: atp.plan.avoidance builds on this module's rows.
        from atp.plan.avoidance import avoid_obstacles

        out = avoid_obstacles(robot, xi[with_obstacles], goal[with_obstacles], [constraints[i] for i in with_obstacles],
                              [vias[i] for i in with_obstacles], cfg)
        for i, r in zip(with_obstacles, out):
            xi[i], clearances[i], avoid_iters[i], errors[i] = r.positions, r.min_clearance_m, r.iterations, r.error
            avoid_start[i] = r.start
            if r.error is None:
                goal_err[i] = r.goal_error_m
                via_errs[i] = r.via_errors
                viol[i] = _violations(r.positions[None], robot.lower, robot.upper)[0]
    seconds = (time.perf_counter() - t0) / max(b, 1)

    results = []
    for i in range(b):
        err = errors[i]
        if not converged[i]:
            extra = bool(vias[i]) or has_start[i] or constraints[i].hold_orientation
            if extra:
                err = InfeasibleConstraintsError(
                    f"constraints cannot all be met: goal error {goal_err[i] * 1000:.3f} mm, via point errors "
                    f"{[round(e, 6) for e in via_errs[i]]} after {iters[i]} iterations",
                    best_distance_m=float(goal_err[i]))
            else:
                err = UnreachableGoalError(
                    f"goal not reached: best distance {goal_err[i] * 1000:.3f} mm after {iters[i]} iterations "
                    f"(tolerance {cfg.goal_tolerance_m * 1000:.3f} mm)", best_distance_m=float(goal_err[i]))
        results.append(ProjectionResult(
            positions=xi[i], goal_error_m=float(goal_err[i]), raw_goal_error_m=float(raw_goal_err[i]),
            via_errors=via_errs[i], raw_via_errors=raw_via[i], iterations=int(iters[i]),
            converged=bool(converged[i]), limits_ok=bool(viol[i] == 0.0), seconds=seconds, error=err,
            min_clearance_m=clearances[i], avoidance_iterations=int(avoid_iters[i]), avoidance_start=avoid_start[i]))
    return results


def _via_error(robot: Robot, xi: np.ndarray, via) -> float:
    t, kind, target, _ = via
    if kind == "joints":
        return float(np.abs(target - xi[t]).max())
    return float(np.linalg.norm(target - robot.fk(xi[t])))


def project_one(robot: Robot, xi: np.ndarray, goal, constraints: Constraints | None = None,
                config: ProjectionConfig | None = None) -> ProjectionResult:
    """Project one trajectory (T, D); raises the item's error if it cannot be met."""
    res = project(robot, np.asarray(xi)[None], np.asarray(goal, dtype=np.float64)[None], constraints, config)[0]
    if res.error is not None:
        raise res.error
    return res

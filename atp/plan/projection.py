"""Projection of decoded trajectories onto their constraints: CHOMP-style covariant updates.

The constraints (atp/plan/constraints.py) are linearised into rows "at waypoint t, w . dq_t = r". One
update is the smallest change in the M-norm (the paper's metric, start held fixed) that satisfies all of
them:

    dxi = A^-1 C^T (C A^-1 C^T)^-1 r,      A = K (x) I_D,  K = M without its fixed start row/column

so every correction is a combination of columns of K^-1, smooth "tents" over the whole trajectory,
never a change of single waypoints. With the goal alone this is the paper's update
xi <- xi + alpha M^-1 [0, ..., 0, J^+ dx] with the step alpha that moves q_T by exactly J^+ dx.
Iterated (Gauss-Newton) until the goal is within tolerance. Obstacles are the next stage's
(atp/plan/avoidance.py); this stage only hands a trajectory over to it earlier (AVOIDANCE_REFINE_FACTOR).

Shapes: xi (B, T, D) rad; goal (B, 3) m; start (B, D) rad.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from atp.errors import InfeasibleConstraintsError, InvalidArgumentError, UnreachableGoalError
from atp.kernels import chain as chain_kernels
from atp.metric import metric
from atp.plan.constraints import (ORIENTATION_TOLERANCE_RAD, PSEUDO_INVERSE_DAMPING, Constraints, ProjectionConfig, Via, apply_start,
                                  constraint_rows, hand_orientation, resolve_vias, via_error, violations)
from atp.robot.ik import reach_batch
from atp.robot.kinematics import Robot
from atp.robot.orientation import HandOrientation

# Once below the tolerance, iterate on to this fraction of it: Gauss-Newton converges quadratically,
# so the one or two extra iterations (~50 us each) take the error from ~1e-5 m to ~1e-14 m, as
# precise as a general constrained optimizer gets.
REFINE_FACTOR = 1e-8
# With obstacles the trajectory goes on to the avoidance, which takes the goal on itself (goal rows and a
# goal step on every iteration; its plan is accepted below the tolerance): this stage stops once within the
# tolerance (docs/decisions.md: the avoidance's hand-over).
AVOIDANCE_REFINE_FACTOR = 1.0
# the best iterate of a projection that does not converge: goal error (m) + via errors + this x angle (rad)
ORIENTATION_WEIGHT_M = 0.1
MAX_STEP_RAD = 0.2                  # largest joint change of one iteration with an orientation or more rows
# An item with an orientation target that the projection cannot meet from its decoded final posture gets
# one more start: the final postures that meet the pose by IK from RETARGET_SEEDS seeds around it
# (RETARGET_SCALES_RAD noise, in turn; the first seed is the posture itself), the nearest of them, onto
# which the decoded motion is bent by the goal ramp (so its shape stays), then projected as any other.
RETARGET_SEEDS = 64
RETARGET_SCALES_RAD = (0.0, 0.3, 0.6, 1.0, 1.6)
RETARGET_SEED = 0


@dataclass
class ProjectionResult:
    """One projected trajectory. positions (T, D) rad; errors in m (goal, position via points) or rad.
    vias: the item's via points as resolved for the next stages."""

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
    vias: list[Via] = field(default_factory=list)
    orientation: HandOrientation | None = None      # the item's target for the hand's final orientation
    orientation_error_rad: float | None = None      # its angle to the target at the end (rad), and the
    raw_orientation_error_rad: float | None = None  # decoded trajectory's
    retargeted: bool = False                        # planned from another final posture (RETARGET_SEEDS)

    @property
    def success(self) -> bool:
        return self.converged and self.error is None


def _solve_rows(kinv: np.ndarray, rows_t: np.ndarray, rows_w: np.ndarray, resid: np.ndarray) -> np.ndarray:
    """Smallest-M-norm change meeting rows (t_a, w_a) . dxi = r_a. rows_t (R,), rows_w (R, D), resid (R,)
    -> dxi (T, D)."""
    gram = kinv[np.ix_(rows_t, rows_t)] * (rows_w @ rows_w.T)
    gram[np.diag_indices_from(gram)] += PSEUDO_INVERSE_DAMPING**2
    lam = np.linalg.solve(gram, resid)
    return kinv[:, rows_t] @ (lam[:, None] * rows_w)


def _project_general(robot: Robot, xi: np.ndarray, goal: np.ndarray, cons: Constraints, cfg: ProjectionConfig,
                     vias: list[Via], orientation: HandOrientation | None
                     ) -> tuple[np.ndarray, int, bool, list[float], float | None]:
    """Projection of one trajectory (T, D) with every kind of constraint. Returns (xi, iterations,
    converged, via errors, the angle to the orientation target (rad) or None)."""
    t_count, dof = xi.shape
    kinv = metric(t_count).m_pinv   # K^-1 with the fixed start's row and column zero
    eye = np.eye(dof)
    best, best_err, best_angle = xi.copy(), np.inf, None
    via_err = []
    for it in range(cfg.max_iterations + 1):
        rows = constraint_rows(robot, xi, goal, cons, orientation, vias, cfg.goal_tolerance_m,
                               cfg.joint_limit_margin_rad, eye)
        ok, goal_err, via_err, within_limits = rows.ok, rows.goal_error_m, rows.via_errors, rows.within_limits
        score = goal_err + sum(via_err) + (rows.orientation_error_rad or 0.0) * ORIENTATION_WEIGHT_M
        if score < best_err and within_limits:
            best, best_err, best_angle = xi.copy(), score, rows.orientation_error_rad
        if ok:
            return xi, it, True, via_err, rows.orientation_error_rad
        if it == cfg.max_iterations:
            break
        step = _solve_rows(kinv, rows.t, rows.w, rows.resid)
        # A trust region: far from the constraints, a full Gauss-Newton step overshoots.
        biggest = np.abs(step).max()
        if biggest > MAX_STEP_RAD:
            step *= MAX_STEP_RAD / biggest
        xi = xi + step
    if best_angle is None and orientation is not None:
        best_angle = orientation.error_rad(robot.fk_pose(best[-1])[:3, :3])
    return best, cfg.max_iterations, False, via_err, best_angle


def _project_goal_batch(robot: Robot, xi: np.ndarray, goal: np.ndarray, cfg: ProjectionConfig,
                        active: np.ndarray, refine: np.ndarray, orientations: list[HandOrientation | None]
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Covariant projection onto the goal (and the hand's final orientation) of the active items of the
    batch (the common case): every row is at the last waypoint, so the smallest M-norm change is the goal
    ramp times the damped least-squares step of the rows, xi_t += ramp_t W^+ r. Position-only items are
    iterated together; an item with an orientation target in one compiled loop (kernels.chain.pose_projection,
    its step within the trust region MAX_STEP_RAD).

    xi (B, T, D) is updated in place; goal (B, 3); orientations (B,) targets or None. An item leaves the
    loop once its errors are below their refinement targets, refine (B,) times the tolerances. Returns (xi,
    iterations (B,), raw goal error (B,), final goal error (B,), raw and final angle to the orientation
    target (B,) rad); the errors of inactive items (and the angles of items without a target) are NaN.
    """
    b, t_count, dof = xi.shape
    ramp = metric(t_count).goal_ramp()
    ramp = ramp / ramp[-1]        # alpha such that q_T moves by exactly the J^+ step
    iters = np.zeros(b, dtype=int)
    raw, final, raw_angle, angle = (np.full(b, np.nan) for _ in range(4))
    refine = np.asarray(refine, dtype=np.float64)
    target = cfg.goal_tolerance_m * refine
    turning = np.array([o is not None for o in orientations])
    chain = robot.chain
    for i in np.flatnonzero(active & turning):
        mode, rot = orientations[i].kernel_target()
        row = np.ascontiguousarray(xi[i])
        iters[i], raw[i], raw_angle[i], final[i], angle[i] = chain_kernels.pose_projection(
            row, np.ascontiguousarray(goal[i]), rot, int(mode), ramp, float(target[i]),
            float(orientations[i].tolerance_rad * refine[i]), int(cfg.max_iterations), PSEUDO_INVERSE_DAMPING,
            MAX_STEP_RAD, chain._base, chain._sin_part, chain._cos_part, chain.axes, chain.tail)
        xi[i] = row
    todo = np.nonzero(active & ~turning)[0]
    lam2 = PSEUDO_INVERSE_DAMPING**2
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
    return xi, iters, raw, final, raw_angle, angle


def _retarget(robot: Robot, xi: np.ndarray, goal: np.ndarray, orientation: HandOrientation,
              cfg: ProjectionConfig) -> np.ndarray | None:
    """xi (T, D) bent by the goal ramp onto the nearest final posture that meets the goal and the orientation
    (IK from RETARGET_SEEDS seeds around its final posture, within the limits less the margin), or None
    when no seed reaches it. Deterministic."""
    dof = xi.shape[1]
    scales = np.resize(np.asarray(RETARGET_SCALES_RAD), RETARGET_SEEDS)
    noise = np.random.default_rng(RETARGET_SEED).standard_normal((RETARGET_SEEDS, dof))
    lo, hi = robot.lower + cfg.joint_limit_margin_rad, robot.upper - cfg.joint_limit_margin_rad
    ends = reach_batch(robot, goal, orientation, xi[-1] + scales[:, None] * noise, lo, hi)
    if len(ends) == 0:
        return None
    end = ends[int(np.argmin(np.abs(ends - xi[-1]).sum(axis=1)))]
    ramp = metric(len(xi)).goal_ramp()
    return xi + (ramp / ramp[-1])[:, None] * (end - xi[-1])[None, :]


def project(robot: Robot, xi: np.ndarray, goal: np.ndarray, constraints: list[Constraints] | Constraints | None = None,
            config: ProjectionConfig | None = None) -> list[ProjectionResult]:
    """Project a batch of decoded trajectories xi (B, T, D) onto their goals (B, 3) and constraints
    (their obstacles aside: the avoidance's). Never raises for one item's failure: an item that cannot be
    met carries `error` (UnreachableGoalError or InfeasibleConstraintsError with the best distance achieved).
    """
    t0 = time.perf_counter()
    cfg = config or ProjectionConfig()
    xi = np.array(xi, dtype=np.float64)
    goal = np.asarray(goal, dtype=np.float64)
    b, constraints = _check_batch(robot, xi, goal, constraints)
    t_count = xi.shape[1]
    starts = [c.start for c in constraints]
    has_start = np.array([s is not None for s in starts])
    if has_start.any():
        s = np.array([s if s is not None else xi[i, 0] for i, s in enumerate(starts)], dtype=np.float64)
        xi = apply_start(xi, s)
    vias = [resolve_vias(c, t_count) for c in constraints]
    raw_via = [[via_error(robot, xi[i], v) for v in vias[i]] for i in range(b)]
    holds = [i for i, c in enumerate(constraints) if c.hold_orientation]
    decoded_rot = dict(zip(holds, robot.fk_pose(xi[holds, -1])[:, :3, :3])) if holds else {}
    orientations = [hand_orientation(c, decoded_rot.get(i)) for i, c in enumerate(constraints)]

    simple = np.array([not vias[i] for i in range(b)])
    original = xi.copy()
    refine = np.array([AVOIDANCE_REFINE_FACTOR if c.obstacles else REFINE_FACTOR for c in constraints])
    xi, iters, raw_goal_err, goal_err, raw_angle, angle = _project_goal_batch(robot, xi, goal, cfg, simple, refine,
                                                                             orientations)
    state = _Batch(xi, iters, goal_err, angle, goal_err < cfg.goal_tolerance_m, [[] for _ in range(b)],
                   np.zeros(b, dtype=bool))
    state.converged &= ~(np.nan_to_num(angle) >= [o.tolerance_rad if o else np.inf for o in orientations])
    limits_on = np.array([c.joint_limits for c in constraints])
    viol = violations(xi, robot.lower, robot.upper)
    for i in np.nonzero(~simple | (limits_on & (viol > 0)))[0]:
        # The general path starts again from the decoded trajectory (with its start applied) so that
        # the limits shape the whole correction, not a patch on top of the goal-only one.
        state.general(robot, i, original[i], goal[i], constraints[i], cfg, vias[i], orientations[i])
    for i in np.nonzero(~state.converged & np.array([o is not None for o in orientations]))[0]:
        bent = _retarget(robot, original[i], goal[i], orientations[i], cfg)
        if bent is not None:
            state.general(robot, i, bent, goal[i], constraints[i], cfg, vias[i], orientations[i], retarget=True)
    for i in range(b):
        if np.isnan(raw_goal_err[i]):
            raw_goal_err[i] = np.linalg.norm(robot.fk(original[i, -1]) - goal[i])
        if orientations[i] is not None and np.isnan(raw_angle[i]):
            raw_angle[i] = orientations[i].error_rad(robot.fk_pose(original[i, -1])[:3, :3])
    viol = violations(state.xi, robot.lower, robot.upper)
    seconds = (time.perf_counter() - t0) / max(b, 1)
    results = []
    for i in range(b):
        o = orientations[i]
        err = None
        if not state.converged[i]:
            extra = bool(vias[i]) or has_start[i] or o is not None
            err = _not_met(float(state.goal_err[i]), state.via_errs[i], int(state.iters[i]), cfg, extra,
                           constraints[i], None if o is None else float(state.angle[i]))
        results.append(ProjectionResult(
            positions=state.xi[i], goal_error_m=float(state.goal_err[i]), raw_goal_error_m=float(raw_goal_err[i]),
            via_errors=state.via_errs[i], raw_via_errors=raw_via[i], iterations=int(state.iters[i]),
            converged=bool(state.converged[i]), limits_ok=bool(viol[i] == 0.0), seconds=seconds, error=err,
            vias=vias[i], orientation=o, orientation_error_rad=None if o is None else float(state.angle[i]),
            raw_orientation_error_rad=None if o is None else float(raw_angle[i]), retargeted=bool(state.retargeted[i])))
    return results


@dataclass
class _Batch:
    """The projected batch so far: xi (B, T, D), iterations, goal errors (m), angles to the orientation
    targets (rad, NaN without one), converged, via errors and whether an item was retargeted (B,)."""

    xi: np.ndarray
    iters: np.ndarray
    goal_err: np.ndarray
    angle: np.ndarray
    converged: np.ndarray
    via_errs: list[list[float]]
    retargeted: np.ndarray

    def general(self, robot: Robot, i: int, xi: np.ndarray, goal: np.ndarray, cons: Constraints,
                cfg: ProjectionConfig, vias: list[Via], orientation: HandOrientation | None,
                retarget: bool = False) -> None:
        """Item i projected by the general path from xi (T, D) (a retarget replaces it only if it converges)."""
        out, it, conv, verr, angle = _project_general(robot, xi, goal, cons, cfg, vias, orientation)
        if retarget and not conv:
            return
        self.xi[i], self.iters[i], self.converged[i], self.via_errs[i] = out, it, conv, verr
        self.goal_err[i] = np.linalg.norm(robot.fk(out[-1]) - goal)
        self.angle[i] = np.nan if angle is None else angle
        self.retargeted[i] = retarget


def _check_batch(robot: Robot, xi: np.ndarray, goal: np.ndarray, constraints) -> tuple[int, list[Constraints]]:
    """The batch's size B and one Constraints per item; InvalidArgumentError naming a mis-shaped argument."""
    if xi.ndim != 3 or xi.shape[2] != robot.dof:
        raise InvalidArgumentError(f"xi: expected (B, T, {robot.dof}), got {xi.shape}", field="xi")
    b = xi.shape[0]
    if goal.shape != (b, 3):
        raise InvalidArgumentError(f"goal: expected ({b}, 3), got {goal.shape}", field="goal")
    if constraints is None or isinstance(constraints, Constraints):
        constraints = [constraints or Constraints()] * b
    if len(constraints) != b:
        raise InvalidArgumentError(f"constraints: expected {b}, got {len(constraints)}", field="constraints")
    return b, list(constraints)


def _not_met(goal_err: float, via_errs: list[float], iterations: int, cfg: ProjectionConfig, extra: bool,
             cons: Constraints, angle: float | None) -> InfeasibleConstraintsError | UnreachableGoalError:
    """The typed error of an item that did not converge: with constraints besides the goal (extra), that
    they cannot all be met (naming the orientation's field and the best angle reached, when it is the
    orientation that is missed); else that the goal is not reached."""
    if angle is not None and cons.orientation_field is not None and not angle < _tolerance_of(cons):
        field = cons.orientation_field
        return InfeasibleConstraintsError(
            f"the pose cannot be taken within the joint limits: the closest plan found ends {angle:.4f} rad "
            f"({np.degrees(angle):.2f} deg) from the orientation (tolerance {_tolerance_of(cons):.4f} rad) and "
            f"{goal_err * 1000:.3f} mm from the goal, after {iterations} iterations", best_distance_m=goal_err,
            field=field)
    if extra:
        return InfeasibleConstraintsError(
            f"constraints cannot all be met: goal error {goal_err * 1000:.3f} mm, via point errors "
            f"{[round(e, 6) for e in via_errs]} after {iterations} iterations", best_distance_m=goal_err)
    return UnreachableGoalError(
        f"goal not reached: best distance {goal_err * 1000:.3f} mm after {iterations} iterations "
        f"(tolerance {cfg.goal_tolerance_m * 1000:.3f} mm)", best_distance_m=goal_err)


def _tolerance_of(cons: Constraints) -> float:
    if cons.goal_orientation is not None:
        return cons.goal_orientation.tolerance_rad
    if cons.goal_axis is not None:
        return cons.goal_axis.tolerance_rad
    return ORIENTATION_TOLERANCE_RAD


def project_one(robot: Robot, xi: np.ndarray, goal, constraints: Constraints | None = None,
                config: ProjectionConfig | None = None) -> ProjectionResult:
    """Project one trajectory (T, D); raises the item's error if it cannot be met."""
    res = project(robot, np.asarray(xi)[None], np.asarray(goal, dtype=np.float64)[None], constraints, config)[0]
    if res.error is not None:
        raise res.error
    return res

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
from atp.metric import metric
from atp.plan.constraints import (PSEUDO_INVERSE_DAMPING, Constraints, ProjectionConfig, Via, apply_start,
                                  constraint_rows, resolve_vias, via_error, violations)
from atp.robot.kinematics import Robot

# Once below the tolerance, iterate on to this fraction of it: Gauss-Newton converges quadratically,
# so the one or two extra iterations (~50 us each) take the error from ~1e-5 m to ~1e-14 m, as
# precise as a general constrained optimizer gets.
REFINE_FACTOR = 1e-8
# With obstacles the trajectory goes on to the avoidance, which takes the goal on itself (goal rows and a
# goal step on every iteration; its plan is accepted below the tolerance): this stage stops once within the
# tolerance (docs/decisions.md: the avoidance's hand-over).
AVOIDANCE_REFINE_FACTOR = 1.0
MAX_STEP_RAD = 0.2                  # largest joint change of one general-path iteration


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
                     vias: list[Via]) -> tuple[np.ndarray, int, bool, list[float]]:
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

    simple = np.array([not vias[i] and not constraints[i].hold_orientation for i in range(b)])
    original = xi.copy()
    refine = np.array([AVOIDANCE_REFINE_FACTOR if c.obstacles else REFINE_FACTOR for c in constraints])
    xi, iters, raw_goal_err, goal_err = _project_goal_batch(robot, xi, goal, cfg, simple, refine)
    converged = goal_err < cfg.goal_tolerance_m
    via_errs: list[list[float]] = [[] for _ in range(b)]
    limits_on = np.array([c.joint_limits for c in constraints])
    viol = violations(xi, robot.lower, robot.upper)
    for i in np.nonzero(~simple | (limits_on & (viol > 0)))[0]:
        # The general path starts again from the decoded trajectory (with its start applied) so that
        # the limits shape the whole correction, not a patch on top of the goal-only one.
        out, it, conv, verr = _project_general(robot, original[i], goal[i], constraints[i], cfg, vias[i])
        xi[i], iters[i], converged[i], via_errs[i] = out, it, conv, verr
        goal_err[i] = np.linalg.norm(robot.fk(out[-1]) - goal[i])
        if np.isnan(raw_goal_err[i]):
            raw_goal_err[i] = np.linalg.norm(robot.fk(original[i, -1]) - goal[i])
        viol[i] = violations(out[None], robot.lower, robot.upper)[0]
    seconds = (time.perf_counter() - t0) / max(b, 1)
    results = []
    for i in range(b):
        err = None
        if not converged[i]:
            extra = bool(vias[i]) or has_start[i] or constraints[i].hold_orientation
            err = _not_met(float(goal_err[i]), via_errs[i], int(iters[i]), cfg, extra)
        results.append(ProjectionResult(
            positions=xi[i], goal_error_m=float(goal_err[i]), raw_goal_error_m=float(raw_goal_err[i]),
            via_errors=via_errs[i], raw_via_errors=raw_via[i], iterations=int(iters[i]),
            converged=bool(converged[i]), limits_ok=bool(viol[i] == 0.0), seconds=seconds, error=err, vias=vias[i]))
    return results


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


def _not_met(goal_err: float, via_errs: list[float], iterations: int, cfg: ProjectionConfig,
             extra: bool) -> InfeasibleConstraintsError | UnreachableGoalError:
    """The typed error of an item that did not converge: with constraints besides the goal (extra), that
    they cannot all be met; else that the goal is not reached."""
    if extra:
        return InfeasibleConstraintsError(
            f"constraints cannot all be met: goal error {goal_err * 1000:.3f} mm, via point errors "
            f"{[round(e, 6) for e in via_errs]} after {iterations} iterations", best_distance_m=goal_err)
    return UnreachableGoalError(
        f"goal not reached: best distance {goal_err * 1000:.3f} mm after {iterations} iterations "
        f"(tolerance {cfg.goal_tolerance_m * 1000:.3f} mm)", best_distance_m=goal_err)


def project_one(robot: Robot, xi: np.ndarray, goal, constraints: Constraints | None = None,
                config: ProjectionConfig | None = None) -> ProjectionResult:
    """Project one trajectory (T, D); raises the item's error if it cannot be met."""
    res = project(robot, np.asarray(xi)[None], np.asarray(goal, dtype=np.float64)[None], constraints, config)[0]
    if res.error is not None:
        raise res.error
    return res

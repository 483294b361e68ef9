"""Shared by the benchmarks: printing a result and writing it as JSON; the projection problem as SLSQP's
pieces (the baseline that bench_projection and bench_obstacles race)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from atp.metric import chomp_metric


def emit(result: dict, out: Path | None) -> None:
    """Print the result as JSON and, with `out`, write it there (folders created)."""
    text = json.dumps(result, indent=2)
    print(text)
    if out:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text)


def slsqp_goal_problem(robot, t_count: int, goal: np.ndarray, ref: np.ndarray):
    """The projection's problem over x = xi[1:] flattened ((T-1) D,), the start held out: the smoothness
    cost 0.5 (x - ref)^T A (x - ref) in the CHOMP metric (A = K kron I_D), with its gradient; the goal
    constraint FK(x_T) - goal (3,) m and its Jacobian (3, (T-1) D); the joint bounds of every waypoint.
    -> (objective, goal_constraint, goal_jacobian, bounds), as scipy's minimize takes them."""
    dof = robot.dof
    a = np.kron(chomp_metric(t_count)[1:, 1:], np.eye(dof))

    def objective(x):
        d = x - ref
        return 0.5 * d @ a @ d, a @ d

    def goal_constraint(x):
        return robot.fk(x[-dof:]) - goal

    def goal_jacobian(x):
        jac = np.zeros((3, x.size))
        jac[:, -dof:] = robot.jacobian(x[-dof:])[:3]
        return jac

    bounds = list(zip(np.tile(robot.lower, t_count - 1), np.tile(robot.upper, t_count - 1)))
    return objective, goal_constraint, goal_jacobian, bounds

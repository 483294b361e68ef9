"""Shared by the benchmarks: printing a result and writing it as JSON; the projection problem as SLSQP's
pieces (the baseline that bench_projection and bench_obstacles race)."""

from __future__ import annotations

import json
import os
import platform
import shlex
import subprocess
import sys
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from atp.metric import chomp_metric


def run_meta() -> dict:
    """Where and when a result was made: the date (UTC), the machine, the command line and, inside a git
    checkout, the code's revision. bench.report prints these beside each figure."""
    exe = os.path.relpath(sys.executable) if sys.executable else "python"
    if exe.startswith(".."):
        exe = "python"
    spec = getattr(sys.modules.get("__main__"), "__spec__", None)
    if spec is not None and spec.name:
        command = f"{exe} -m {spec.name} {shlex.join(sys.argv[1:])}".rstrip()
    else:
        command = shlex.join([exe, *sys.argv])
    meta = {"date": datetime.now(timezone.utc).date().isoformat(),
            "machine": f"{os.cpu_count()} CPUs, {platform.platform()}",
            "platform": platform.platform(), "cpu_count": os.cpu_count(),
            "argv": list(sys.argv), "command": command}
    try:
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=Path(__file__).resolve().parent,
                             capture_output=True, text=True, timeout=10)
        if rev.returncode == 0 and rev.stdout.strip():
            meta["git_revision"] = rev.stdout.strip()
    except (OSError, subprocess.SubprocessError):
        pass
    return meta


def emit(result: dict, out: Path | None) -> None:
    """Print the result as JSON and, with `out`, write it there (folders created). A "meta" block
    (run_meta) is added to `result` itself, after the measurement, so that a benchmark writing the same
    dict its own way afterwards (bench.generalization) carries it too; a result that has one keeps it."""
    result.setdefault("meta", run_meta())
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

"""Projection speed and accuracy against a general constrained optimizer, side by side in one run.

Problem: the decoded trajectory of the bundled model for goals spread through the workspace box.
  ours:  covariant goal projection (atp.plan.projection.project), tolerance 0.1 mm
  SLSQP: scipy.optimize.minimize(method="SLSQP") minimising the M-norm distance to the decoded
         trajectory, subject to FK(q_T) = goal (equality) and the joint bounds, start held fixed,
         with analytic gradients of the objective and the constraint (its best case).
Reports per-call times (median over repeats) and goal errors of both, and the ratios.

    python -m bench.bench_projection [--goals 8] [--repeats 20] [--out bench/results/projection.json]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch
from scipy.optimize import minimize

from bench.common import emit, slsqp_goal_problem
from atp.constants import PAPER_WORKSPACE_BOX_M
from atp.plan.projection import project
from atp.store import load_model

TARGET_SPEEDUP = 200.0
TARGET_SINGLE_MS = 0.5
TARGET_BATCH64_MS = 5.0
# Errors below this are float64 rounding of a ~1 m kinematic chain, not a difference in method.
NUMERIC_NOISE_M = 1e-12
STORE = Path(__file__).resolve().parent.parent / "model_store"


def decoded(loaded, goals: np.ndarray, codes: np.ndarray) -> np.ndarray:
    m = loaded.model
    c = torch.nn.functional.one_hot(torch.as_tensor(codes), m.config.latent_discrete).float()
    z = torch.zeros(len(goals), m.config.latent_continuous)
    return m.decode(torch.as_tensor(goals, dtype=torch.float32), c, z).double().numpy()


def slsqp(robot, xi0: np.ndarray, goal: np.ndarray) -> tuple[np.ndarray, float]:
    """The same problem for a general optimizer. xi0 (T, D) -> (xi (T, D), seconds)."""
    t_count, dof = xi0.shape
    x0 = xi0[1:].ravel()
    obj, cons, cons_jac, bounds = slsqp_goal_problem(robot, t_count, goal, x0)
    t0 = time.perf_counter()
    res = minimize(obj, x0, jac=True, method="SLSQP", bounds=bounds,
                   constraints=[{"type": "eq", "fun": cons, "jac": cons_jac}],
                   options={"maxiter": 200, "ftol": 1e-12})
    dt = time.perf_counter() - t0
    out = xi0.copy()
    out[1:] = res.x.reshape(t_count - 1, dof)
    return out, dt


def time_ours(robot, xi: np.ndarray, goals: np.ndarray, repeats: int) -> tuple[float, list]:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        res = project(robot, xi, goals)
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--goals", type=int, default=8, help="problems solved by SLSQP (slow)")
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--out", type=Path)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    loaded = load_model(STORE, "lwr4-grasp")
    robot = loaded.robot
    rng = np.random.default_rng(0)
    box = np.array(PAPER_WORKSPACE_BOX_M)
    goals = rng.uniform(box[:, 0], box[:, 1], size=(64, 3))
    codes = np.array(sorted(set(loaded.manifest.get("demo_codes", [0]))) * 64)[:64]
    xi = decoded(loaded, goals, codes)
    project(robot, xi[:1], goals[:1])  # warm-up

    singles, ours_err, slsqp_times, slsqp_err = [], [], [], []
    for i in range(args.goals):
        t, res = time_ours(robot, xi[i:i + 1], goals[i:i + 1], args.repeats)
        singles.append(t)
        ours_err.append(res[0].goal_error_m)
        out, dt = slsqp(robot, xi[i], goals[i])
        slsqp_times.append(dt)
        slsqp_err.append(float(np.linalg.norm(robot.fk(out[-1]) - goals[i])))
    batch_t, batch_res = time_ours(robot, xi, goals, args.repeats)
    single_ms = float(np.median(singles)) * 1000
    slsqp_ms = float(np.median(slsqp_times)) * 1000
    report = {
        "problems": args.goals,
        "ours_single_ms_median": single_ms,
        "ours_batch64_ms": batch_t * 1000,
        "ours_goal_error_m_max": float(max(ours_err)),
        "ours_batch64_goal_error_m_max": float(max(r.goal_error_m for r in batch_res)),
        "slsqp_ms_median": slsqp_ms,
        "slsqp_goal_error_m_max": float(max(slsqp_err)),
        "speedup_vs_slsqp": slsqp_ms / single_ms,
        "targets": {"speedup_vs_slsqp": f">= {TARGET_SPEEDUP}", "single_ms": f"< {TARGET_SINGLE_MS}",
                    "batch64_ms": f"< {TARGET_BATCH64_MS}", "goal_error": "ours <= SLSQP's"},
        "met": {"speedup": slsqp_ms / single_ms >= TARGET_SPEEDUP, "single": single_ms < TARGET_SINGLE_MS,
                "batch64": batch_t * 1000 < TARGET_BATCH64_MS,
                "error": max(ours_err) <= max(max(slsqp_err), NUMERIC_NOISE_M)},
        "error_comparison": f"ours <= max(SLSQP's, {NUMERIC_NOISE_M} m): below a picometre both are float64 noise",
    }
    emit(report, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())

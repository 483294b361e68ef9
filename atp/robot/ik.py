"""Damped least-squares inverse kinematics (pure function of the robot's FK and Jacobian)."""

from __future__ import annotations

import numpy as np

from atp.kernels import parallel as parallel_kernels
from atp.robot.kinematics import Robot
from atp.robot.orientation import HandOrientation, orientation_error

IK_POSITION_TOL_M = 1e-7
IK_ORIENTATION_TOL_RAD = 1e-6
IK_DAMPING = 1e-3
IK_NULLSPACE_GAIN = 0.1
# reach_batch: goal postures from many seeds (the avoidance's other final postures, the sampled starts)
REACH_ITERATIONS = 150
REACH_TOLERANCE_M = 1e-6      # position (m) and, with an orientation, its angle (rad)
REACH_DAMPING = 1e-2


def solve_ik(
    robot: Robot,
    target_position: np.ndarray,
    target_rotation: np.ndarray | None,
    q_seed: np.ndarray,
    q_rest: np.ndarray | None = None,
    max_iterations: int = 300,
) -> tuple[np.ndarray, float]:
    """One IK solve from a seed. target_position (3,) m, target_rotation (3, 3) or None, q_seed (D,).

    The redundancy is spent pulling towards q_rest (D,) (default: the seed) in the Jacobian's null
    space, so that consecutive solves along a path stay on one arm configuration.
    Returns (q (D,), position error m). Joints are kept inside the limits.
    """
    q_rest = np.array(q_seed if q_rest is None else q_rest, dtype=np.float64)
    q = np.array(q_seed, dtype=np.float64)
    err_p = np.inf
    for _ in range(max_iterations):
        pose, jac = robot.fk_and_jacobian(q[None])
        pose, jac = pose[0], jac[0]
        dp = target_position - pose[:3, 3]
        err_p = float(np.linalg.norm(dp))
        if target_rotation is None:
            e, j = dp, jac[:3]
            done = err_p < IK_POSITION_TOL_M
        else:
            dr = orientation_error(pose[:3, :3], target_rotation)
            e, j = np.concatenate([dp, dr]), jac
            done = err_p < IK_POSITION_TOL_M and np.linalg.norm(dr) < IK_ORIENTATION_TOL_RAD
        if done:
            break
        j_pinv = j.T @ np.linalg.inv(j @ j.T + IK_DAMPING**2 * np.eye(len(e)))
        null = np.eye(robot.dof) - j_pinv @ j
        dq = j_pinv @ e + IK_NULLSPACE_GAIN * null @ (q_rest - q)
        q = np.clip(q + dq, robot.lower, robot.upper)
    return q, err_p


def solve_ik_batch(
    robot: Robot,
    target_position: np.ndarray,
    target_rotation: np.ndarray | None,
    q_seed: np.ndarray,
    q_rest: np.ndarray | None = None,
    max_iterations: int = 300,
    nullspace_gain: float = IK_NULLSPACE_GAIN,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`solve_ik` for a batch at once, item by item the same iteration (an item stops when it meets
    the tolerances). target_position (B, 3) m, target_rotation (B, 3, 3) or None, q_seed (B, D),
    q_rest (B, D) (default: the seeds). Returns (q (B, D), position error (B,) m, orientation error
    (B,) rad; 0 without target rotations)."""
    q = np.array(q_seed, dtype=np.float64)
    q_rest = q.copy() if q_rest is None else np.asarray(q_rest, dtype=np.float64)
    target_position = np.asarray(target_position, dtype=np.float64)
    b, dof = q.shape
    err_p, err_r = np.full(b, np.inf), np.zeros(b)
    todo = np.arange(b)
    rows = 3 if target_rotation is None else 6
    eye_rows, eye_dof = IK_DAMPING**2 * np.eye(rows), np.eye(dof)
    for _ in range(max_iterations + 1):
        pose, jac = robot.fk_and_jacobian(q[todo])
        dp = target_position[todo] - pose[:, :3, 3]
        err_p[todo] = np.linalg.norm(dp, axis=1)
        if target_rotation is None:
            e, j = dp, jac[:, :3]
            done = err_p[todo] < IK_POSITION_TOL_M
        else:
            dr = orientation_error(pose[:, :3, :3], target_rotation[todo])
            err_r[todo] = np.linalg.norm(dr, axis=1)
            e, j = np.concatenate([dp, dr], axis=1), jac
            done = (err_p[todo] < IK_POSITION_TOL_M) & (err_r[todo] < IK_ORIENTATION_TOL_RAD)
        keep = ~done
        todo, e, j = todo[keep], e[keep], j[keep]
        if len(todo) == 0 or _ == max_iterations:
            break
        jt = np.swapaxes(j, 1, 2)
        j_pinv = jt @ np.linalg.inv(j @ jt + eye_rows)
        null = eye_dof - j_pinv @ j
        dq = np.einsum("bij,bj->bi", j_pinv, e) + nullspace_gain * np.einsum("bij,bj->bi", null, q_rest[todo] - q[todo])
        q[todo] = np.clip(q[todo] + dq, robot.lower, robot.upper)
    return q, err_p, err_r


def _c64(a) -> np.ndarray:
    """a as a C-contiguous float64 array: the compiled kernels get one argument type (numba compiles one
    version per layout)."""
    return np.ascontiguousarray(a, dtype=np.float64)


def reach_batch(robot: Robot, goal: np.ndarray, orientation: HandOrientation | None, seeds: np.ndarray,
                 lower: np.ndarray, upper: np.ndarray, iterations: int = REACH_ITERATIONS,
                 tolerance_m: float = REACH_TOLERANCE_M, damping: float = REACH_DAMPING) -> np.ndarray:
    """Damped least-squares IK for the goal (3,) position (and the hand orientation's rows: six for a whole
    one, five for an axis) from seeds (K, D), kept within [lower, upper], each seed stopping once it is within tolerance_m / 100 (the
    escalation's many seeds: most converge in ~15 iterations, the rest are out of reach from where they
    started) -> the configurations (R, D) within tolerance_m (and rad) of the goal. Unlike solve_ik_batch:
    one goal for every seed, no pull in the null space (the seeds' spread is the point), and the solutions
    that miss are dropped."""
    chain = robot.chain
    mode, target = (0, np.eye(3)) if orientation is None else orientation.kernel_target()
    q, ok = parallel_kernels.reach(_c64(seeds).reshape(-1, robot.dof), _c64(goal), _c64(target), int(mode),
                                _c64(lower), _c64(upper),
                                int(iterations), float(tolerance_m), float(damping), chain._base, chain._sin_part,
                                chain._cos_part, chain.axes, chain.tail)
    return q[ok]

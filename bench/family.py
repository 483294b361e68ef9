"""A family of demonstrations for the family benchmark (issue 26): several kinds of motion on the lwr4
arm, each taught at several goals, whose detour depends non-linearly on the goal.

The teacher is the one of the paper's demonstrations (`model_store/demos/make_paper_demos.py`): key
poses (`atp_sim.teach.KeyPose`) joined by minimum-jerk segments through IK
(`atp_sim.teach.teach_by_key_poses`), all from the robot's home posture, T = 50 waypoints. It is pure
and deterministic: the same kind and goal give the same trajectory, bit for bit.

The kinds (goal g = (x, y, z) m, base frame; u_a = (g_a - box low_a) / box width_a in [0, 1]; each
detour is non-linear in the goal and peaks in the middle of the box along its axis):
  side   the hand horizontal, pointing along the approach; it comes in the last APPROACH_LENGTH_M
         straight along the horizontal line from SIDE_PIVOT_XY_M (behind the box, towards the robot)
         through the goal (yaw atan2(x - p_x, -(y - p_y)), up to +-19 degrees), from a pre-grasp pose
         lifted by 0.03 + 0.15 sin^2(pi u_x) m: highest in the middle of the box, lowest at its x ends.
  top    the hand pointing down, yawed to face TOP_PIVOT_XY_M in front of the box (atan2, up to +-32
         degrees at the corners nearest it), it comes down vertically onto the goal from
         0.08 + 0.14 sin^2(pi u_y) m above it.
  sweep  the hand tilted SWEEP_TILT_DEG from vertical towards -x, it passes a via pose beside the goal,
         0.06 + 0.14 sin^2(pi u_y) m in +x and SWEEP_VIA_HEIGHT_M above, then sweeps in sideways.

Each kind is demonstrated at the same DEMO_GOALS_UNIT (six goals, a Latin hypercube over the box
BOX_CENTRE_M +- BOX_HALF_M), so a goal alone never tells the kinds apart. The held-out goals are the
nodes of a grid over the box strictly inside the demonstrated goals' convex hull (HULL_MARGIN_M) and at
least HELDOUT_MIN_DISTANCE_M from every demonstrated goal.

A trajectory counts as taught (status "ok") when its last waypoint is on the goal (GOAL_TOL_M), every
waypoint is within the joint limits and no joint moves more than MAX_STEP_RAD between waypoints (no
IK branch flips); otherwise it is None with the status saying why ("unreachable", "limits", "flip").

    python -m bench.family [--out family_demos.npz]     # writes the demonstrations, prints the checks
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Callable

import numpy as np
from scipy.spatial import ConvexHull

from atp.constants import NUM_WAYPOINTS, PAPER_GOAL_M
from atp.learn.demos import Demonstrations, save_demonstrations
from atp.robot.ik import solve_ik_batch
from atp.robot.kinematics import Robot, get_robot
from atp_sim.teach import KeyPose, cartesian_path, frame_from_axes

ROBOT_NAME = "lwr4"

# --- the goals ----------------------------------------------------------------------------------
BOX_CENTRE_M = np.array(PAPER_GOAL_M)
BOX_HALF_M = np.array([0.12, 0.06, 0.06])     # x, y, z; y beyond -0.76 m leaves the top grasp's reach
# Six goals in units of BOX_HALF_M: a Latin hypercube (six levels per axis, each used once) with the
# largest convex hull of its kind (26 % of the box), so each non-linear detour is sampled at six values.
DEMO_GOALS_UNIT = np.array([
    [-1.0, -0.6, -0.2],
    [-0.6, 0.2, 1.0],
    [-0.2, 1.0, -0.6],
    [0.2, -0.2, -1.0],
    [0.6, -1.0, 0.6],
    [1.0, 0.6, 0.2],
])
HELDOUT_GRID_STEP_M = 0.025         # the held-out goals' grid spacing (per axis)
HELDOUT_MIN_DISTANCE_M = 0.03       # no held-out goal this close to a demonstrated goal
HULL_MARGIN_M = 0.005               # held-out goals at least this far inside the demonstrated goals' hull

# --- the teacher ---------------------------------------------------------------------------------
TRANSFER_S, APPROACH_S = 1.0, 0.5   # key pose durations: their ratio is the paper's (2 s + 1 s); the
                                    # absolute values only set how many IK solves the dense path takes
DENSE_IK_ITERATIONS = 30            # teach_by_key_poses' dense_iterations (its docstring: ~10x faster
                                    # than 300, the same keys)
# The last waypoint: teach_by_key_poses' refinement (IK pulled towards home in the null space), which
# stalls 1-2 um off the goal where the pull is strong (teach_by_key_poses then refuses at 1 um), then
# this many iterations without the pull (to ~1e-10 m, the posture moving by ~1e-6 rad).
FINAL_POLISH_ITERATIONS = 50
FINAL_ORIENTATION_TOL_RAD = 1e-4    # the final key pose's hand orientation, after the polish
APPROACH_LENGTH_M = 0.12            # side: the straight approach along the hand's axis
SIDE_LIFT_BASE_M, SIDE_LIFT_AMPLITUDE_M = 0.03, 0.15     # side: the pre-grasp pose's lift above the goal
SIDE_PIVOT_XY_M = np.array([0.0, -0.30])                   # side: the approach comes from this point's side
TOP_DESCENT_BASE_M, TOP_DESCENT_AMPLITUDE_M = 0.08, 0.14   # top: the vertical descent onto the goal
TOP_PIVOT_XY_M = np.array([0.0, -0.45])                    # top: the hand's yaw faces this point
SWEEP_TILT_DEG = 45.0                                      # sweep: the hand's tilt from vertical towards -x
SWEEP_OFFSET_BASE_M, SWEEP_OFFSET_AMPLITUDE_M = 0.06, 0.14  # sweep: the via pose's distance beside the goal
SWEEP_VIA_HEIGHT_M = 0.05                                  # sweep: the via pose's height above the goal

# --- the checks ----------------------------------------------------------------------------------
GOAL_TOL_M = 1e-4                   # the last waypoint's hand position to the goal
MAX_STEP_RAD = 0.3                  # largest joint change between waypoints (a wrist flip is ~3 rad)
STATUS_OK, STATUS_UNREACHABLE, STATUS_LIMITS, STATUS_FLIP = "ok", "unreachable", "limits", "flip"


def box_m() -> np.ndarray:
    """The goals' box (3, 2) m: per axis (low, high)."""
    return np.stack([BOX_CENTRE_M - BOX_HALF_M, BOX_CENTRE_M + BOX_HALF_M], axis=1)


def _unit(goal: np.ndarray, axis: int) -> float:
    """The goal's place along one axis of the box, 0 at its low side, 1 at its high side."""
    low, high = box_m()[axis]
    return float((goal[axis] - low) / (high - low))


def _yawed_x(home_rot: np.ndarray, yaw: float) -> np.ndarray:
    """The home hand's x axis, made horizontal and turned by yaw (rad) about the vertical (3,)."""
    hx = home_rot[:, 0] * np.array([1.0, 1.0, 0.0])
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([c * hx[0] - s * hx[1], s * hx[0] + c * hx[1], 0.0])


# --- the kinds: goal (3,) m -> key poses after home ---------------------------------------------
def side_lift_m(goal: np.ndarray) -> float:
    """The side approach's pre-grasp height above the goal (m): 0.03 + 0.15 sin^2(pi u_x)."""
    return SIDE_LIFT_BASE_M + SIDE_LIFT_AMPLITUDE_M * np.sin(np.pi * _unit(goal, 0)) ** 2


def side_yaw_rad(goal: np.ndarray) -> float:
    """The side approach's direction in the horizontal plane, from -y (rad): from SIDE_PIVOT_XY_M."""
    v = goal[:2] - SIDE_PIVOT_XY_M
    return float(np.arctan2(v[0], -v[1]))


def side_keys(robot: Robot, goal: np.ndarray) -> list[KeyPose]:
    """Hand horizontal along the line from the pivot through the goal, from a lifted pre-grasp pose."""
    yaw = side_yaw_rad(goal)
    d = np.array([np.sin(yaw), -np.cos(yaw), 0.0])          # the approach: away from the pivot
    rot = frame_from_axes(d, [0.0, 0.0, 1.0])
    pre = goal - APPROACH_LENGTH_M * d + np.array([0.0, 0.0, side_lift_m(goal)])
    return [KeyPose(pre, rot, TRANSFER_S), KeyPose(goal, rot, APPROACH_S)]


def top_yaw_rad(goal: np.ndarray) -> float:
    """The top grasp's hand yaw from the home hand's (rad): facing TOP_PIVOT_XY_M."""
    v = goal[:2] - TOP_PIVOT_XY_M
    return float(np.arctan2(v[0], -v[1]))


def top_descent_m(goal: np.ndarray) -> float:
    """The top grasp's vertical descent onto the goal (m): 0.08 + 0.14 sin^2(pi u_y)."""
    return TOP_DESCENT_BASE_M + TOP_DESCENT_AMPLITUDE_M * np.sin(np.pi * _unit(goal, 1)) ** 2


def top_keys(robot: Robot, goal: np.ndarray) -> list[KeyPose]:
    """Hand pointing down, yawed to face the pivot, coming down vertically onto the goal."""
    home_rot = robot.fk_pose(robot.home)[:3, :3]
    rot = frame_from_axes([0.0, 0.0, -1.0], _yawed_x(home_rot, top_yaw_rad(goal)))
    above = goal + np.array([0.0, 0.0, top_descent_m(goal)])
    return [KeyPose(above, rot, TRANSFER_S), KeyPose(goal, rot, APPROACH_S)]


def sweep_offset_m(goal: np.ndarray) -> float:
    """The sweep's via pose beside the goal, in +x (m): 0.06 + 0.14 sin^2(pi u_y)."""
    return SWEEP_OFFSET_BASE_M + SWEEP_OFFSET_AMPLITUDE_M * np.sin(np.pi * _unit(goal, 1)) ** 2


def sweep_keys(robot: Robot, goal: np.ndarray) -> list[KeyPose]:
    """Hand tilted towards -x, through a via pose beside and above the goal, then sideways onto it."""
    tilt = np.radians(SWEEP_TILT_DEG)
    rot = frame_from_axes([-np.sin(tilt), 0.0, -np.cos(tilt)], [0.0, -1.0, 0.0])
    via = goal + np.array([sweep_offset_m(goal), 0.0, SWEEP_VIA_HEIGHT_M])
    return [KeyPose(via, rot, TRANSFER_S), KeyPose(goal, rot, APPROACH_S)]


KINDS: dict[str, Callable[[Robot, np.ndarray], list[KeyPose]]] = {
    "side": side_keys, "top": top_keys, "sweep": sweep_keys}


def kinds() -> tuple[str, ...]:
    """The kinds' names, in the order of the demonstrations."""
    return tuple(KINDS)


def demo_goals(kind: str) -> np.ndarray:
    """The goals (N, 3) m at which `kind` is demonstrated (the same for every kind)."""
    if kind not in KINDS:
        raise KeyError(f"unknown kind {kind!r}; kinds: {', '.join(KINDS)}")
    return BOX_CENTRE_M + DEMO_GOALS_UNIT * BOX_HALF_M


def inside_hull(points: np.ndarray, vertices: np.ndarray, margin_m: float) -> np.ndarray:
    """points (G, 3) m at least margin_m inside the convex hull of vertices (N, 3) m -> (G,) bool."""
    eq = ConvexHull(vertices).equations                   # rows (normal (3,), offset): n.x + b <= 0 inside
    return np.all(points @ eq[:, :3].T + eq[:, 3] <= -margin_m, axis=1)


def heldout_goals() -> np.ndarray:
    """The held-out goals (G, 3) m: the nodes of a HELDOUT_GRID_STEP_M grid over the box (centred on it)
    inside every kind's demonstrated goals' hull by HULL_MARGIN_M and HELDOUT_MIN_DISTANCE_M from each
    of their goals; x slowest, z fastest."""
    box = box_m()
    axes = []
    for low, high in box:
        n = int(np.floor((high - low) / HELDOUT_GRID_STEP_M + 1e-9))
        axes.append(0.5 * (low + high) + HELDOUT_GRID_STEP_M * (np.arange(n + 1) - n / 2))
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    keep = np.ones(len(grid), dtype=bool)
    for kind in KINDS:
        goals = demo_goals(kind)
        near = np.linalg.norm(grid[:, None] - goals[None], axis=-1).min(axis=1)
        keep &= inside_hull(grid, goals, HULL_MARGIN_M) & (near >= HELDOUT_MIN_DISTANCE_M)
    return grid[keep]


# --- teaching ---------------------------------------------------------------------------------------
def classify(robot: Robot, traj: np.ndarray, goal: np.ndarray) -> str:
    """The checks of one taught trajectory (T, D) rad at goal (3,) m -> a status."""
    if np.linalg.norm(robot.fk(traj[-1]) - goal) >= GOAL_TOL_M:
        return STATUS_UNREACHABLE
    if not np.all(robot.within_limits(traj)):
        return STATUS_LIMITS
    if np.abs(np.diff(traj, axis=0)).max() >= MAX_STEP_RAD:
        return STATUS_FLIP
    return STATUS_OK


def teach(robot: Robot, kind: str, goal) -> np.ndarray | None:
    """The teacher's trajectory (T, D) rad of `kind` at goal (3,) m, or None where it cannot teach it
    (see `classify`; `teach_batch` says why)."""
    traj, status = teach_batch(robot, kind, np.asarray(goal, dtype=np.float64)[None])
    return traj[0] if status[0] == STATUS_OK else None


def teach_batch(robot: Robot, kind: str, goals: np.ndarray) -> tuple[np.ndarray, list[str]]:
    """The kind taught at goals (G, 3) m -> (positions (G, T, D) rad, NaN where not taught; statuses (G,)).

    `atp_sim.teach.teach_by_key_poses(robot, keys, T, DENSE_IK_ITERATIONS)` along the kind's key poses,
    its IK solve after solve batched over the goals by `solve_ik_batch` (`solve_ik` item by item; the
    kind's key poses share their durations, so every goal's dense path has the same times), ~10x faster
    than one goal at a time; then the last waypoint polished (FINAL_POLISH_ITERATIONS)."""
    goals = np.asarray(goals, dtype=np.float64).reshape(-1, 3)
    home_pose = robot.fk_pose(robot.home)
    start = KeyPose(home_pose[:3, 3], home_pose[:3, :3], 0.0)
    key_sets = [KINDS[kind](robot, g) for g in goals]
    paths = [cartesian_path(start, keys) for keys in key_sets]
    times = paths[0][0]
    positions = np.stack([p[1] for p in paths])              # (G, N, 3) m
    rotations = np.stack([p[2] for p in paths])              # (G, N, 3, 3)
    rest = np.broadcast_to(robot.home, (len(goals), robot.dof))
    q = np.array(rest)
    dense = [q]
    for k in range(1, len(times)):
        q, _, _ = solve_ik_batch(robot, positions[:, k], rotations[:, k], q, rest, DENSE_IK_ITERATIONS)
        dense.append(q)
    dense = np.stack(dense, axis=1)                          # (G, N, D)
    sample_t = np.linspace(0.0, times[-1], NUM_WAYPOINTS)
    traj = np.stack([np.stack([np.interp(sample_t, times, d[:, j]) for j in range(robot.dof)], axis=1)
                     for d in dense])                        # (G, T, D)
    last_p = np.stack([keys[-1].position for keys in key_sets])
    last_r = np.stack([keys[-1].rotation for keys in key_sets])
    traj[:, -1], _, _ = solve_ik_batch(robot, last_p, last_r, traj[:, -1], rest)
    traj[:, -1], _, err_r = solve_ik_batch(robot, last_p, last_r, traj[:, -1], None, FINAL_POLISH_ITERATIONS,
                                           nullspace_gain=0.0)
    traj[:, 0] = robot.home
    status = [STATUS_UNREACHABLE if err_r[i] > FINAL_ORIENTATION_TOL_RAD else classify(robot, traj[i], goals[i])
              for i in range(len(goals))]
    traj[[s != STATUS_OK for s in status]] = np.nan
    return traj, status


# --- demonstrations and ground truth ---------------------------------------------------------------
def demonstrations(robot: Robot) -> Demonstrations:
    """Every kind at each of its demo goals, labelled "<kind>_<i>" (labels for scoring only). Raises
    RuntimeError naming the first demonstration the teacher cannot teach."""
    trajs, labels = [], []
    for kind in KINDS:
        taught, status = teach_batch(robot, kind, demo_goals(kind))
        for i, (traj, st) in enumerate(zip(taught, status)):
            if st != STATUS_OK:
                raise RuntimeError(f"the teacher cannot teach {kind}_{i} at {demo_goals(kind)[i]}: {st}")
            trajs.append(traj)
            labels.append(f"{kind}_{i}")
    return Demonstrations(robot=robot.name, joint_names=tuple(robot.joint_names), positions=np.stack(trajs),
                          labels=tuple(labels))


def make_demos(path, robot: Robot | None = None) -> Demonstrations:
    """Write the family's demonstrations (N, T, D) rad to `path` (.npz, atp.learn.demos' format)."""
    demos = demonstrations(robot or get_robot(ROBOT_NAME))
    save_demonstrations(Path(path), demos)
    return demos


def ground_truth(robot: Robot, goals: np.ndarray | None = None) -> dict:
    """The teacher's trajectory of every kind at every goal (default: the held-out goals) ->
    {"kinds": (K,), "goals": (G, 3) m, "positions": (K, G, T, D) rad (NaN where not taught),
    "status": (K, G) str}. ~4 s a kind for 35 goals."""
    goals = heldout_goals() if goals is None else np.asarray(goals, dtype=np.float64).reshape(-1, 3)
    taught = [teach_batch(robot, kind, goals) for kind in KINDS]
    return {"kinds": kinds(), "goals": goals, "positions": np.stack([t for t, _ in taught]),
            "status": np.array([s for _, s in taught], dtype=str)}


def check(robot: Robot, positions: np.ndarray, goals: np.ndarray) -> dict:
    """The checks' figures over trajectories (..., T, D) rad at goals (..., 3) m (NaN ones skipped):
    the largest goal error (m), the largest waypoint step (rad), whether all are within the limits."""
    flat, g = positions.reshape(-1, *positions.shape[-2:]), np.broadcast_to(goals, positions.shape[:-2] + (3,))
    ok = ~np.isnan(flat).any(axis=(1, 2))
    flat, g = flat[ok], g.reshape(-1, 3)[ok]
    return {"trajectories": int(ok.sum()),
            "max_goal_error_m": float(np.linalg.norm(robot.fk(flat[:, -1]) - g, axis=1).max()),
            "max_step_rad": float(np.abs(np.diff(flat, axis=1)).max()),
            "within_limits": bool(np.all(robot.within_limits(flat)))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("family_demos.npz"), help="the demonstrations (.npz)")
    args = ap.parse_args(argv)
    robot = get_robot(ROBOT_NAME)
    demos = make_demos(args.out, robot)
    goals = np.concatenate([demo_goals(k) for k in KINDS])
    gt = ground_truth(robot)
    report = {"demonstrations": str(args.out), "labels": list(demos.labels),
              "demos": check(robot, demos.positions, goals),
              "heldout_goals": len(gt["goals"]),
              "heldout_taught": {k: int(np.sum(s == STATUS_OK)) for k, s in zip(gt["kinds"], gt["status"])},
              "heldout": check(robot, gt["positions"], gt["goals"][None])}
    print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())

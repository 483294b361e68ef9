"""Is a scene of bench_obstacles solvable at all? A sampling-based check, offline and bounded in time.

The planner is local: it bends the decoded motion. When it refuses a scene, either no collision-free
motion exists, or one exists that the local method did not find. This tells them apart, with the
planner's own arm model and certification (atp/avoidance.py: spheres fitted to the URDF, the clearance,
the swept margin between configurations), and nothing of the planner's method:

1. goal configurations: damped least-squares IK for the goal position from `--ik-seeds` random
   configurations within the joint limits (orientation free, as the planner's goal is), kept when the arm
   there keeps the clearance;
2. RRT-Connect in joint space between the start posture and that set of goal configurations (a forest),
   every edge certified by the planner's swept check on a subdivision of at most EDGE_STEP_RAD per joint,
   for at most `--seconds` per scene;
3. a path found is shortened (random shortcuts, each certified) and resampled to the planner's T
   waypoints; whether that trajectory passes the planner's certification is reported too (a stronger
   statement: a plan in the planner's own form exists).

"Solvable" is proven by a path. "No path in the time bound" is evidence, not proof; "no collision-free
goal configuration among N IK solutions" is stronger evidence (the goal region itself is blocked).

    python -m bench.scene_feasibility --from bench/results/obstacles.json --failed-only \
        --seconds 30 --out bench/results/obstacles_feasibility.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from atp.arm_spheres import arm_spheres
from atp.avoidance import BatchObstacles, evaluate
from atp.constants import JOINT_LIMIT_MARGIN_RAD
from atp.obstacles import Obstacle
from atp.store import load_model
from bench.common import emit

STORE = Path(__file__).resolve().parent.parent / "model_store"
EDGE_STEP_RAD = 0.04          # largest joint change between two checked configurations of an edge
EXTEND_STEP_RAD = 0.4         # RRT's largest step (joint-space Euclidean)
IK_ITERATIONS = 150
IK_TOL_M = 1e-6
SHORTCUT_TRIES = 300


class SceneChecker:
    """The planner's sphere model and certification against one scene's obstacles (clearance m)."""

    def __init__(self, robot, arm, obstacles, clearance: float):
        self.robot, self.arm = robot, arm
        self.batch = BatchObstacles.of([list(obstacles)])
        self.clearance = clearance
        self.lo = robot.lower + JOINT_LIMIT_MARGIN_RAD
        self.hi = robot.upper - JOINT_LIMIT_MARGIN_RAD
        self.checks = 0

    def configs_free(self, q: np.ndarray) -> np.ndarray:
        """q (K, D) -> (K,) bool: every sphere keeps the clearance at that configuration."""
        k = len(q)
        c = evaluate(self.robot, self.arm, self.batch, np.zeros(k, dtype=int), np.full(k, self.clearance),
                     q[:, None, :], buffer_m=0.0, with_jacobian=False)
        self.checks += k
        return ~(c.min_e < 0)

    def motion_free(self, q: np.ndarray) -> bool:
        """The joint-linear motion through configurations q (N, D), certified as the planner certifies a
        plan (swept margins), after subdividing so that no joint moves more than EDGE_STEP_RAD."""
        pieces = [q[:1]]
        for a, b in zip(q[:-1], q[1:]):
            n = max(1, int(np.ceil(np.abs(b - a).max() / EDGE_STEP_RAD)))
            f = np.arange(1, n + 1)[:, None] / n
            pieces.append(a + f * (b - a))
        path = np.concatenate(pieces)
        self.checks += len(path)
        return self.trajectory_free(path)

    def trajectory_free(self, xi: np.ndarray) -> bool:
        c = evaluate(self.robot, self.arm, self.batch, np.zeros(1, dtype=int), np.array([self.clearance]),
                     xi[None], buffer_m=0.0, with_jacobian=False)
        return not bool(c.min_e[0] < 0)


def goal_configurations(robot, checker: SceneChecker, goal: np.ndarray, seeds: int, rng) -> np.ndarray:
    """From `seeds` random IK starts: (the configurations reaching the goal position (R, D), those of
    them that keep the clearance (G, D))."""
    q = rng.uniform(checker.lo, checker.hi, size=(seeds, robot.dof))
    for _ in range(IK_ITERATIONS):
        pose, jac = robot.fk_and_jacobian(q)
        dx = goal - pose[:, :3, 3]
        jp = jac[:, :3]
        jjt = jp @ np.swapaxes(jp, 1, 2) + 1e-4 * np.eye(3)
        dq = np.einsum("bji,bj->bi", jp, np.linalg.solve(jjt, dx[..., None])[..., 0])
        q = np.clip(q + dq, checker.lo, checker.hi)
    err = np.linalg.norm(robot.fk(q) - goal, axis=1)
    q = q[err < IK_TOL_M]
    return q, (q[checker.configs_free(q)] if len(q) else q)


def _steer(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    d = b - a
    n = np.linalg.norm(d)
    return b if n <= EXTEND_STEP_RAD else a + d * (EXTEND_STEP_RAD / n)


class _Tree:
    def __init__(self, roots: np.ndarray):
        self.nodes = [r for r in roots]
        self.parent = [-1] * len(roots)
        self.arr = np.array(roots)

    def add(self, q, parent) -> int:
        self.nodes.append(q)
        self.parent.append(parent)
        self.arr = np.vstack([self.arr, q[None]])
        return len(self.nodes) - 1

    def nearest(self, q) -> int:
        return int(np.argmin(((self.arr - q) ** 2).sum(axis=1)))

    def path_to_root(self, k) -> list:
        out = []
        while k >= 0:
            out.append(self.nodes[k])
            k = self.parent[k]
        return out


def rrt_connect(checker: SceneChecker, start: np.ndarray, goals: np.ndarray, seconds: float, rng):
    """A certified joint-space path (N, D) from start to one of goals (G, D), or None within the time."""
    if checker.motion_free(np.stack([start, goals[0]])):
        return np.stack([start, goals[0]])
    ta, tb = _Tree(start[None]), _Tree(goals)
    t_end = time.perf_counter() + seconds
    a_is_start = True
    while time.perf_counter() < t_end:
        target = rng.uniform(checker.lo, checker.hi)
        k = ta.nearest(target)
        new = _steer(ta.nodes[k], target)
        if not checker.motion_free(np.stack([ta.nodes[k], new])):
            ta, tb, a_is_start = tb, ta, not a_is_start
            continue
        ka = ta.add(new, k)
        # connect: extend the other tree towards the new node until it gets there or is blocked
        kb = tb.nearest(new)
        while True:
            step = _steer(tb.nodes[kb], new)
            if not checker.motion_free(np.stack([tb.nodes[kb], step])):
                break
            kb = tb.add(step, kb)
            if np.allclose(step, new):
                pa, pb = ta.path_to_root(ka)[::-1], tb.path_to_root(kb)[1:]
                path = np.array(pa + pb)
                return path if a_is_start else path[::-1]
        ta, tb, a_is_start = tb, ta, not a_is_start
    return None


def shortcut(checker: SceneChecker, path: np.ndarray, rng, tries: int = SHORTCUT_TRIES) -> np.ndarray:
    path = list(path)
    for _ in range(tries):
        if len(path) < 3:
            break
        i, j = sorted(rng.choice(len(path), 2, replace=False))
        if j - i < 2:
            continue
        if checker.motion_free(np.stack([path[i], path[j]])):
            path = path[:i + 1] + path[j:]
    return np.array(path)


def resample(path: np.ndarray, count: int) -> np.ndarray:
    """count configurations equally spaced along the joint-space polyline path (N, D)."""
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    u = np.linspace(0.0, s[-1], count)
    return np.stack([np.interp(u, s, path[:, d]) for d in range(path.shape[1])], axis=1)


def check_scene(robot, arm, start, goal, obstacles, clearance, seconds, ik_seeds, t_count, rng) -> dict:
    t0 = time.perf_counter()
    checker = SceneChecker(robot, arm, obstacles, clearance)
    out = {"start_free": bool(checker.configs_free(start[None])[0])}
    reached, goals = goal_configurations(robot, checker, goal, ik_seeds, rng)
    out["goal_configurations"] = int(len(reached))
    out["goal_configurations_free"] = int(len(goals))
    if not out["start_free"] or len(goals) == 0:
        out.update(solvable=False, verdict="no collision-free goal configuration" if len(goals) == 0
                   else "start in collision", seconds=time.perf_counter() - t0)
        return out
    path = rrt_connect(checker, start, goals, seconds, rng)
    out["seconds_search"] = time.perf_counter() - t0
    if path is None:
        out.update(solvable=None, verdict=f"no path found in {seconds:.0f} s", checks=checker.checks,
                   seconds=time.perf_counter() - t0)
        return out
    short = shortcut(checker, path, rng)
    xi = resample(short, t_count)
    out.update(solvable=True, verdict="path found", path_vertices=int(len(path)), shortcut_vertices=int(len(short)),
               as_waypoints_certified=checker.trajectory_free(xi),
               goal_error_m=float(np.linalg.norm(robot.fk(xi[-1]) - goal)), checks=checker.checks,
               seconds=time.perf_counter() - t0, waypoints=xi.tolist())
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--from", dest="source", type=Path, required=True,
                    help="a bench_obstacles result (its rows carry the scenes' goals; scenes are regenerated)")
    ap.add_argument("--failed-only", action="store_true", help="only the scenes the planner refused")
    ap.add_argument("--scenes", type=str, default=None, help="comma-separated scene numbers (default: all rows)")
    ap.add_argument("--seconds", type=float, default=30.0, help="RRT time bound per scene")
    ap.add_argument("--ik-seeds", type=int, default=400)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path)
    args = ap.parse_args(argv)

    src = json.loads(args.source.read_text())
    rows = src["rows"]
    if args.failed_only:
        rows = [r for r in rows if not r["success"]]
    if args.scenes:
        want = {int(s) for s in args.scenes.split(",")}
        rows = [r for r in rows if r["scene"] in want]
    loaded = load_model(STORE, "lwr4-grasp")
    from atp.planner import Planner
    planner = Planner(loaded)
    robot = planner.robot
    arm = arm_spheres(robot)
    rng = np.random.default_rng(args.seed)
    out_rows = []
    for r in rows:
        obstacles = [Obstacle(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in o.items()})
                     for o in r["scene_obstacles"]]
        res = check_scene(robot, arm, planner.home, np.array(r["goal"]), obstacles, src["config"]["clearance_m"],
                          args.seconds, args.ik_seeds, loaded.model.config.num_waypoints, rng)
        res.update(scene=r["scene"], obstacles=r["obstacles"], planner_success=r["success"])
        out_rows.append(res)
        print(f"scene {r['scene']}: {r['obstacles']} obstacles, planner {'ok' if r['success'] else 'refused'}: "
              f"{res['verdict']} ({res['goal_configurations_free']} free goal configurations, "
              f"{res['seconds']:.1f} s)", file=sys.stderr)
    summary = {
        "scenes": len(out_rows),
        "solvable": sum(r["solvable"] is True for r in out_rows),
        "solvable_as_planner_waypoints": sum(bool(r.get("as_waypoints_certified")) for r in out_rows),
        "no_free_goal_configuration": sum(r["goal_configurations_free"] == 0 for r in out_rows),
        "no_path_in_time": sum(r["solvable"] is None for r in out_rows),
        "config": {"seconds": args.seconds, "ik_seeds": args.ik_seeds, "edge_step_rad": EDGE_STEP_RAD,
                   "extend_step_rad": EXTEND_STEP_RAD, "seed": args.seed, "source": str(args.source)},
        "rows": out_rows,
    }
    emit(summary, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())

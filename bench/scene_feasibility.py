"""Is a scene of bench_obstacles solvable at all? A sampling-based check, offline and bounded in time.

The planner is local: it bends the decoded motion. When it refuses a scene, either no collision-free
motion exists, or one exists that the local method did not find. This tells them apart, with the
planner's own arm model and certification (atp/plan/avoidance.py: spheres fitted to the URDF, the clearance,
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

"solvable": true is proven by a path; false only when the start posture itself collides; null otherwise
("verdict" says why): no path in the time bound is evidence, not proof; no collision-free goal
configuration among thousands of IK solutions is stronger evidence (the goal region itself is blocked).

    python -m bench.scene_feasibility --from bench/results/obstacles.json --failed-only \
        --seconds 30 --out bench/results/obstacles_feasibility.json

`--failed-in OLD.json` takes the scenes another run (same seed, so the same scenes) refused instead.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from atp.robot.spheres import arm_spheres
from atp.constants import JOINT_LIMIT_MARGIN_RAD
from atp.plan.obstacles import Obstacle
from atp.plan.sampling import (EDGE_STEP_RAD, EXTEND_STEP_RAD, SceneCheck, goal_configurations, resample, rrt_connect,
                          shortcut)
from atp.store import load_model
from bench.common import emit

STORE = Path(__file__).resolve().parent.parent / "model_store"
SHORTCUT_TRIES = 300


def check_scene(robot, arm, start, goal, obstacles, clearance, seconds, ik_seeds, t_count, rng) -> dict:
    t0 = time.perf_counter()
    checker = SceneCheck(robot, arm, obstacles, clearance, robot.lower + JOINT_LIMIT_MARGIN_RAD,
                         robot.upper - JOINT_LIMIT_MARGIN_RAD)
    out = {"start_free": bool(checker.configs_free(start[None])[0])}
    seeds = rng.uniform(checker.lower, checker.upper, size=(ik_seeds, robot.dof))
    reached = []
    goals = []
    for chunk in np.array_split(seeds, max(1, ik_seeds // 1000)):
        r_, g_ = goal_configurations(robot, checker, goal, None, chunk)
        reached.append(r_)
        goals.append(g_)
    reached, goals = np.concatenate(reached), np.concatenate(goals)
    out["goal_configurations"] = int(len(reached))
    out["goal_configurations_free"] = int(len(goals))
    if not out["start_free"] or len(goals) == 0:
        # a start in collision is proof; no clear goal posture among the IK solutions is evidence only
        out.update(solvable=False if not out["start_free"] else None,
                   verdict="start in collision" if not out["start_free"] else "no collision-free goal configuration",
                   seconds=time.perf_counter() - t0)
        return out
    path = rrt_connect(checker, start, goals, rng, seconds=seconds)
    out["seconds_search"] = time.perf_counter() - t0
    if path is None:
        out.update(solvable=None, verdict=f"no path found in {seconds:.0f} s", checks=checker.checks,
                   seconds=time.perf_counter() - t0)
        return out
    short = shortcut(checker, path, rng, SHORTCUT_TRIES)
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
    ap.add_argument("--failed-in", type=Path, default=None,
                    help="only the scenes refused in this (possibly older) bench_obstacles result, same seed")
    ap.add_argument("--seconds", type=float, default=30.0, help="RRT time bound per scene")
    ap.add_argument("--ik-seeds", type=int, default=20000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path)
    args = ap.parse_args(argv)

    src = json.loads(args.source.read_text())
    rows = src["rows"]
    if args.failed_only:
        rows = [r for r in rows if not r["success"]]
    if args.failed_in:
        refused = {r["scene"] for r in json.loads(args.failed_in.read_text())["rows"] if not r["success"]}
        rows = [r for r in rows if r["scene"] in refused]
    if args.scenes:
        want = {int(s) for s in args.scenes.split(",")}
        rows = [r for r in rows if r["scene"] in want]
    loaded = load_model(STORE, "lwr4-grasp")
    from atp.plan.planner import Planner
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
        "no_path_in_time": sum(r["verdict"].startswith("no path") for r in out_rows),
        "config": {"seconds": args.seconds, "ik_seeds": args.ik_seeds, "edge_step_rad": EDGE_STEP_RAD,
                   "extend_step_rad": EXTEND_STEP_RAD, "seed": args.seed, "source": str(args.source)},
        "rows": out_rows,
    }
    emit(summary, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())

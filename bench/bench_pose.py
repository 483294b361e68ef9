"""Pose goals: the hand's final orientation, whole (goal_orientation) or in part (goal_axis, yaw free).

  accuracy   goals spread over the bundled model's goal region (the demonstrations' codes in turn, z = 0),
             each with a target orientation turned 5-30 degrees from the decoded one about a random axis
             (whole) or the decoded hand z axis turned 5-30 degrees (axis). Reachable: an IK of the pose
             from 64 seeds uniform over the joint range (the planner's compiled IK, 150 iterations) finds
             one. Planned: within 0.1 mm and 1 mrad (whole) or the axis tolerance (10 mrad), judged by
             PyBullet's FK of the URDF (not the planner's kinematics), and within the joint limits.
  time       the plan with a whole orientation against the position-only plan of the same goal (best of 3
             calls each, interleaved, p50 over the goals); the projection against scipy's SLSQP on the
             same problem (M-norm distance to the decoded trajectory, goal position and orientation as
             equalities with exact gradients, joint bounds).
  obstacles  bench_obstacles' scenes (the same generator and seed) planned without an orientation, with the
             obstacle-free plan's own final orientation as goal_orientation, and its hand z axis as
             goal_axis: planned, colliding in PyBullet (8 samples per waypoint interval), p50 against the
             obstacle-free plan with the same orientation; a scene refused as blocked at the goal gets a
             second look (IK of the pose from 4096 uniform seeds, every solution checked).
  sweep      the paper's limitation: z1 from -2 to 2 at the demonstrated goal (code of the bottle grasps),
             the first demonstration's final orientation fixed, against the same sweep without it: the
             final orientation of every plan, and how far apart the hand paths are mid-motion.

    python -m bench.bench_pose [--goals 200] [--slsqp 20] [--scenes 100] [--out bench/results/pose.json]
                               [--figure docs/pose_sweep.png]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from scipy.optimize import minimize

from atp.constants import GOAL_TOLERANCE_M, PAPER_GOAL_M
from atp.errors import AtpError
from atp.learn.region import GoalRegion
from atp.metric import chomp_metric
from atp.plan.constraints import (AXIS_TOLERANCE_RAD, ORIENTATION_TOLERANCE_RAD, Constraints, GoalAxis,
                                  GoalOrientation, apply_start)
from atp.plan.planner import Planner, PlanRequest
from atp.plan.projection import project
from atp.robot.ik import reach_batch
from atp.robot.orientation import HandOrientation, rotation_angle
from atp.robot.spheres import arm_spheres
from atp.store import load_model
from bench.common import emit

STORE = Path(__file__).resolve().parent.parent / "model_store"
TURN_DEG = (5.0, 30.0)
IK_SEEDS = 64
TARGET_PLANNED_SHARE = 0.99
TARGET_TIME_RATIO = 1.5
TARGET_SLSQP_SPEEDUP = 50.0
TARGET_OBSTACLE_RATIO = 5.0          # the obstacle benchmark's own target, with orientations added
TARGET_SWEEP_ORIENTATION_RAD = 1e-3
TARGET_SWEEP_SPREAD_M = 0.02
SWEEP_VALUES = np.linspace(-2.0, 2.0, 9)
SLSQP_MAX_ITER = 200
BLOCKED_CHECK_SEEDS = 4096            # IK seeds of the second look at a scene refused as blocked at the goal
PYBULLET_FK_NOISE_RAD = 1e-6          # PyBullet's rotations are float32: below this, our figures are its noise


def turned(rot: np.ndarray, axis: np.ndarray, degrees: float) -> np.ndarray:
    k = axis / np.linalg.norm(axis)
    a = np.radians(degrees)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return (np.eye(3) + np.sin(a) * kx + (1 - np.cos(a)) * kx @ kx) @ rot


def percentile(values, q):
    return float(np.percentile(values, q)) if len(values) else None


class Bullet:
    """PyBullet's FK of the model's URDF (the independent judge)."""

    def __init__(self, robot):
        from atp_sim.world import World
        self.world = World(robot, with_objects=False)

    def pose(self, q) -> tuple[np.ndarray, np.ndarray]:
        self.world.set_joints(q)
        return self.world.ee_pose()

    def close(self):
        self.world.close()


def pose_targets(planner: Planner, rng, count: int) -> list[dict]:
    """count goals in the model's region with the codes its demonstrations use, their decoded final
    orientation turned by TURN_DEG (whole), and the decoded hand z axis turned as much (axis)."""
    region = GoalRegion.from_manifest(planner.loaded.manifest)
    box = np.asarray(region.box_m)
    codes = sorted(set(planner.loaded.manifest.get("demo_codes", [0, 1])))
    out = []
    while len(out) < count:
        goal = rng.uniform(box[:, 0], box[:, 1])
        if not region.contains(goal):
            continue
        c = codes[len(out) % len(codes)]
        xi = planner.decoder(goal[None], np.array([c]), np.zeros((1, planner.z_dim)))
        rot = planner.robot.fk_pose(xi[0, -1])[:3, :3]
        whole = turned(rot, rng.normal(size=3), rng.uniform(*TURN_DEG))
        normal = np.cross(rot[:, 2], rng.normal(size=3))
        direction = turned(np.eye(3), normal, rng.uniform(*TURN_DEG)) @ rot[:, 2]
        out.append({"goal": goal, "c": c, "whole": whole, "direction": direction})
    return out


def reachable(robot, goal, orientation: HandOrientation, rng) -> bool:
    seeds = rng.uniform(robot.lower, robot.upper, size=(IK_SEEDS, robot.dof))
    return len(reach_batch(robot, goal, orientation, seeds, robot.lower, robot.upper)) > 0


def accuracy(planner: Planner, bullet: Bullet, targets: list[dict], rng) -> dict:
    robot = planner.robot
    out = {}
    for kind in ("whole", "axis"):
        rows = []
        for t in targets:
            if kind == "whole":
                cons = Constraints(goal_orientation=GoalOrientation(tuple(map(tuple, t["whole"]))))
                target = HandOrientation(ORIENTATION_TOLERANCE_RAD, rotation=t["whole"])
            else:
                cons = Constraints(goal_axis=GoalAxis((0.0, 0.0, 1.0), tuple(t["direction"])))
                target = HandOrientation(AXIS_TOLERANCE_RAD, axis=np.array([0.0, 0.0, 1.0]), direction=t["direction"])
            res = planner.plan_batch([PlanRequest(goal=tuple(t["goal"]), c=t["c"], constraints=cons)])[0]
            row = {"reachable": reachable(robot, t["goal"], HandOrientation(1e-6, target.rotation, target.axis,
                                                                             target.direction), rng)}
            if isinstance(res, AtpError):
                row.update(planned=False, code=res.code, field=res.field)
            else:
                pos, rot = bullet.pose(res.positions[-1])
                angle = target.error_rad(rot)
                row.update(planned=True, goal_error_m=float(np.linalg.norm(pos - t["goal"])), angle_rad=float(angle),
                           within=bool(np.linalg.norm(pos - t["goal"]) < GOAL_TOLERANCE_M
                                       and angle < target.tolerance_rad + PYBULLET_FK_NOISE_RAD
                                       and robot.within_limits(res.positions).all()))
            rows.append(row)
        reach = [r for r in rows if r["reachable"]]
        unreach = [r for r in rows if not r["reachable"]]
        met = sum(r.get("within", False) for r in reach)
        out[kind] = {
            "goals": len(rows), "reachable_by_ik": len(reach),
            "planned_within_tolerance_of_reachable": met,
            "share_of_reachable": met / max(len(reach), 1),
            "reachable_refused": [{k: r.get(k) for k in ("code", "field")} for r in reach if not r["planned"]],
            "unreachable_refused_typed": sum(not r["planned"] and r.get("code") == "infeasible_constraints"
                                             for r in unreach),
            "unreachable_planned_within": sum(r.get("within", False) for r in unreach),
            "unreachable_other": sum(r["planned"] and not r.get("within", False) for r in unreach),
            "planned_but_outside_tolerance": sum(r["planned"] and not r["within"] for r in rows),
            "goal_error_m_max": max((r["goal_error_m"] for r in rows if r["planned"]), default=None),
            "angle_rad_max_of_planned": max((r["angle_rad"] for r in rows if r["planned"]), default=None),
            "angle_rad_p50_of_planned": percentile([r["angle_rad"] for r in rows if r["planned"]], 50),
        }
        print(f"{kind}: {met} of {len(reach)} reachable planned within tolerance; {len(unreach)} unreachable",
              file=sys.stderr)
    return out


def timed(fn, repeats: int = 3):
    best, res = np.inf, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        res = fn()
        best = min(best, time.perf_counter() - t0)
    return res, best


def plan_times(planner: Planner, targets: list[dict]) -> dict:
    free_s, whole_s = [], []
    for t in targets:
        goal = tuple(t["goal"])
        cons = Constraints(goal_orientation=GoalOrientation(tuple(map(tuple, t["whole"]))))
        free, fs = timed(lambda: planner.plan_batch([PlanRequest(goal=goal, c=t["c"])])[0])
        whole, ws = timed(lambda: planner.plan_batch([PlanRequest(goal=goal, c=t["c"], constraints=cons)])[0])
        if isinstance(free, AtpError) or isinstance(whole, AtpError):
            continue
        free_s.append(fs)
        whole_s.append(ws)
    ratio = float(np.median(whole_s) / np.median(free_s))
    return {"plans_timed": len(free_s), "position_only_p50_ms": float(np.median(free_s)) * 1e3,
            "whole_orientation_p50_ms": float(np.median(whole_s)) * 1e3,
            "whole_orientation_p90_ms": percentile(whole_s, 90) * 1e3, "ratio_p50": ratio,
            "target_ratio": TARGET_TIME_RATIO, "met": ratio <= TARGET_TIME_RATIO}


def slsqp_pose_problem(robot, t_count: int, goal: np.ndarray, target_rot: np.ndarray, ref: np.ndarray):
    """The projection's problem over x = xi[1:] flattened with the pose at the end as equalities: the
    position (3) and the antisymmetric part of R_target R(x_T)^T (3: sin(angle) times the axis, zero
    exactly at the target), with their exact Jacobians ((R_t (a_i x R)^T) per joint, a_i its world axis)."""
    dof = robot.dof
    a = np.kron(chomp_metric(t_count)[1:, 1:], np.eye(dof))

    def objective(x):
        d = x - ref
        return 0.5 * d @ a @ d, a @ d

    def skew_part(m):
        return 0.5 * np.array([m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]])

    def constraint(x):
        pose = robot.fk_pose(x[-dof:])
        return np.concatenate([pose[:3, 3] - goal, skew_part(target_rot @ pose[:3, :3].T)])

    def jacobian(x):
        q = x[-dof:]
        pose, jac = robot.fk_and_jacobian(q[None])
        rot = pose[0, :3, :3]
        out = np.zeros((6, x.size))
        out[:3, -dof:] = jac[0, :3]
        for i, w in enumerate(jac[0, 3:].T):
            wx = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
            out[3:, x.size - dof + i] = skew_part(target_rot @ (wx @ rot).T)
        return out

    bounds = list(zip(np.tile(robot.lower, t_count - 1), np.tile(robot.upper, t_count - 1)))
    return objective, constraint, jacobian, bounds


def against_slsqp(planner: Planner, targets: list[dict]) -> dict:
    robot = planner.robot
    ours_s, theirs_s, ours_err, theirs_err, theirs_ok = [], [], [], [], 0
    for t in targets:
        xi = planner.decoder(t["goal"][None], np.array([t["c"]]), np.zeros((1, planner.z_dim)))
        xi = apply_start(xi, planner.home[None])
        cons = Constraints(goal_orientation=GoalOrientation(tuple(map(tuple, t["whole"]))))
        res, s = timed(lambda: project(robot, xi, t["goal"][None], [cons])[0], repeats=5)
        if res.error is not None:
            continue
        ours_s.append(s)
        ours_err.append(res.orientation_error_rad)
        t_count, dof = xi.shape[1:]
        x0 = xi[0, 1:].ravel()
        obj, con, con_jac, bounds = slsqp_pose_problem(robot, t_count, t["goal"], t["whole"], x0)
        t0 = time.perf_counter()
        out = minimize(obj, x0, jac=True, method="SLSQP", bounds=bounds,
                       constraints=[{"type": "eq", "fun": con, "jac": con_jac}],
                       options={"maxiter": SLSQP_MAX_ITER, "ftol": 1e-12})
        theirs_s.append(time.perf_counter() - t0)
        q_end = out.x[-dof:]
        pose = robot.fk_pose(q_end)
        theirs_err.append(float(rotation_angle(pose[:3, :3], t["whole"])))
        theirs_ok += bool(out.success and np.linalg.norm(pose[:3, 3] - t["goal"]) < GOAL_TOLERANCE_M
                          and theirs_err[-1] < ORIENTATION_TOLERANCE_RAD)
    speedup = float(np.median(theirs_s) / np.median(ours_s))
    return {"problems": len(ours_s), "ours_projection_p50_ms": float(np.median(ours_s)) * 1e3,
            "slsqp_p50_ms": float(np.median(theirs_s)) * 1e3, "speedup_p50": speedup,
            "ours_angle_rad_max": float(max(ours_err)), "slsqp_angle_rad_max": float(max(theirs_err)),
            "slsqp_met_the_pose": theirs_ok, "target_speedup": TARGET_SLSQP_SPEEDUP,
            "met": speedup >= TARGET_SLSQP_SPEEDUP}


def with_obstacles(planner: Planner, scenes: int, seed: int) -> dict:
    """bench_obstacles' scenes with the obstacle-free plan's own final orientation as the goal's."""
    from bench.bench_obstacles import make_scene, pybullet_distance, scene_goals, scene_request
    from atp_sim.world import World

    robot = planner.robot
    arm = arm_spheres(robot)
    rng = np.random.default_rng(seed)
    check_rng = np.random.default_rng(seed + 1)          # the scenes' draws stay bench_obstacles'
    goals = scene_goals()
    rows = []
    with World(robot, with_objects=False) as world:
        i = -1
        while len(rows) < scenes and i < 10 * scenes:
            i += 1
            goal = goals[rng.integers(len(goals))]
            c = i % 2
            free = planner.plan_batch([PlanRequest(goal=tuple(goal), c=c)])[0]
            if isinstance(free, AtpError):
                continue
            obstacles = make_scene(rng, planner, arm, free.positions, goal, int(rng.integers(1, 11)))
            if obstacles is None:
                continue
            rot = robot.fk_pose(free.positions[-1])[:3, :3]
            base = scene_request(goal, c, obstacles)
            row = {"scene": i, "obstacles": len(obstacles)}
            for kind, extra in (("position", {}),
                                ("whole", {"goal_orientation": GoalOrientation(tuple(map(tuple, rot)))}),
                                ("axis", {"goal_axis": GoalAxis((0.0, 0.0, 1.0), tuple(rot[:, 2]))})):
                cons = Constraints(obstacles=base.constraints.obstacles, clearance_m=base.constraints.clearance_m,
                                   **extra)
                free_o, free_s = timed(lambda: planner.plan_batch([PlanRequest(goal=tuple(goal), c=c,
                                                                              constraints=Constraints(**extra))])[0])
                out, obs_s = timed(lambda: planner.plan_batch([PlanRequest(goal=tuple(goal), c=c, constraints=cons)])[0])
                entry = {"free_ms": free_s * 1e3, "obstacles_ms": obs_s * 1e3}
                if isinstance(out, AtpError):
                    blocked = "no collision-free posture" in out.message
                    entry.update(planned=False, code=out.code, field=out.field, goal_blocked=blocked,
                                 blocked_check=blocked_check(robot, arm, goal, extra, cons, check_rng) if blocked else None)
                else:
                    entry.update(planned=True, angle_rad=out.goal_orientation_error_rad,
                                 bullet_m=pybullet_distance(world, out.positions, base.constraints.obstacles))
                row[kind] = entry
            rows.append(row)
            print(f"scene {i}: " + ", ".join(f"{k} {'ok' if row[k]['planned'] else row[k]['code']}"
                                              for k in ("position", "whole", "axis")), file=sys.stderr)
    out = {"scenes": len(rows), "seed": seed, "blocked_check_seeds": BLOCKED_CHECK_SEEDS}
    for kind in ("position", "whole", "axis"):
        planned = [r[kind] for r in rows if r[kind]["planned"]]
        ratio = [r[kind]["obstacles_ms"] / r[kind]["free_ms"] for r in rows if r[kind]["planned"]]
        out[kind] = {
            "planned": len(planned), "planned_share": len(planned) / max(len(rows), 1),
            "refused_goal_blocked": sum(not r[kind]["planned"] and r[kind]["goal_blocked"] for r in rows),
            "blocked_confirmed": sum(not r[kind]["planned"] and r[kind]["goal_blocked"]
                                     and r[kind]["blocked_check"]["clear"] == 0 for r in rows),
            "refused_other": sum(not r[kind]["planned"] and not r[kind]["goal_blocked"] for r in rows),
            "colliding_in_pybullet": sum(p["bullet_m"] < 0 for p in planned),
            "closest_in_pybullet_m": min((p["bullet_m"] for p in planned), default=None),
            "angle_rad_max": max((p["angle_rad"] for p in planned if p["angle_rad"] is not None), default=None),
            "p50_ms": percentile([p["obstacles_ms"] for p in planned], 50),
            "free_p50_ms": percentile([r[kind]["free_ms"] for r in rows if r[kind]["planned"]], 50),
            "p50_ratio": (percentile([p["obstacles_ms"] for p in planned], 50)
                          / percentile([r[kind]["free_ms"] for r in rows if r[kind]["planned"]], 50)) if planned else None,
            "median_per_scene_ratio": percentile(ratio, 50),
        }
        out[kind]["met_time"] = out[kind]["p50_ratio"] is not None and out[kind]["p50_ratio"] <= TARGET_OBSTACLE_RATIO
    out["target_ratio"] = TARGET_OBSTACLE_RATIO
    return out


def blocked_check(robot, arm, goal, extra: dict, cons: Constraints, rng) -> dict:
    """A second look at a scene refused as blocked at the goal, with a budget of its own: IK of the pose
    from BLOCKED_CHECK_SEEDS seeds uniform over the joint range, each solution checked against the scene
    with the clearance (the planner's arm model and certificate) -> solutions found, how many clear."""
    from atp.plan.clearance import BatchObstacles, excess
    from atp.plan.constraints import hand_orientation

    orientation = hand_orientation(Constraints(**extra), None)
    seeds = rng.uniform(robot.lower, robot.upper, size=(BLOCKED_CHECK_SEEDS, robot.dof))
    q = reach_batch(robot, goal, orientation, seeds, robot.lower, robot.upper)
    if len(q) == 0:
        return {"solutions": 0, "clear": 0}
    e, _, _ = excess(robot, arm, BatchObstacles.of([list(cons.obstacles)]), np.zeros(len(q), dtype=int),
                     np.full(len(q), cons.clearance_m), q[:, None, :])
    return {"solutions": int(len(q)), "clear": int((e >= 0).sum())}


def sweep(planner: Planner, figure: Path | None) -> dict:
    """z1 over SWEEP_VALUES at the demonstrated goal, the first demonstration's code and final orientation."""
    robot = planner.robot
    demos = np.load(STORE / "demos" / "paper_grasps_lwr4.npz")["positions"]
    c = int(planner.loaded.manifest["demo_codes"][0])
    rot = robot.fk_pose(demos[0, -1])[:3, :3]
    fixed = Constraints(goal_orientation=GoalOrientation(tuple(map(tuple, rot))))
    runs = {}
    for name, cons in (("orientation_free", Constraints()), ("orientation_fixed", fixed)):
        reqs = [PlanRequest(goal=PAPER_GOAL_M, c=c, z=(0.0, float(v), 0.0, 0.0, 0.0), constraints=cons)
                for v in SWEEP_VALUES]
        plans = planner.plan_batch(reqs)
        ok = [p for p in plans if not isinstance(p, AtpError)]
        angles = [float(rotation_angle(robot.fk_pose(p.positions[-1])[:3, :3], rot)) for p in ok]
        mid = robot.fk(np.stack([p.positions[len(p.positions) // 2] for p in ok]))
        runs[name] = {"planned": len(ok), "final_angle_to_the_demo_rad": angles,
                      "final_angle_max_rad": max(angles), "mid_motion_spread_m":
                      float(np.linalg.norm(mid[:, None] - mid[None], axis=-1).max()), "_plans": ok}
    if figure is not None:
        draw_sweep(robot, runs, figure)
    fixed_run = runs["orientation_fixed"]
    out = {name: {k: v for k, v in r.items() if not k.startswith("_")} for name, r in runs.items()}
    out.update(code=c, values=SWEEP_VALUES.tolist(), goal=list(PAPER_GOAL_M),
               met=bool(fixed_run["planned"] == len(SWEEP_VALUES)
                        and fixed_run["final_angle_max_rad"] < TARGET_SWEEP_ORIENTATION_RAD
                        and fixed_run["mid_motion_spread_m"] >= TARGET_SWEEP_SPREAD_M),
               targets={"final_angle_rad": TARGET_SWEEP_ORIENTATION_RAD, "mid_motion_spread_m": TARGET_SWEEP_SPREAD_M})
    return out


def draw_sweep(robot, runs: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from atp.robot.views import axis_label, robot_view

    paths = {k: [robot.fk(p.positions) for p in r["_plans"]] for k, r in runs.items()}
    view = robot_view(robot, np.concatenate([np.concatenate(v) for v in paths.values()]))
    i, j = view.plane
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.6), sharex=True, sharey=True)
    cmap = plt.get_cmap("viridis")
    for ax, (name, run) in zip(axes, runs.items()):
        for k, (hand, plan) in enumerate(zip(paths[name], run["_plans"])):
            colour = cmap(k / max(len(paths[name]) - 1, 1))
            ax.plot(hand[:, i], hand[:, j], color=colour, lw=1.4, label=f"z1 = {SWEEP_VALUES[k]:+.1f}")
            rot = robot.fk_pose(plan.positions[-1])[:3, :3]
            tip = hand[-1] + 0.08 * rot[:, 2]                      # the hand's z axis at the end
            ax.plot([hand[-1, i], tip[i]], [hand[-1, j], tip[j]], color=colour, lw=2.5)
        fixed = name == "orientation_fixed"
        ax.set_title(("orientation fixed: the path changes, the grasp stays" if fixed else
                      "orientation free (the paper): z1 turns the hand too") +
                     f"\nlargest turn of the hand {np.degrees(run['final_angle_max_rad']):.2f} deg", fontsize=9)
        ax.set_xlim(*view.limits[i])
        ax.set_ylim(*view.limits[j])
        ax.set_aspect("equal")
        ax.set_xlabel(axis_label(i))
        ax.grid(alpha=0.3)
    axes[0].set_ylabel(axis_label(j))
    axes[1].legend(fontsize=7, loc="best")
    fig.suptitle("a sweep of z1 at the demonstrated goal: hand paths and the hand's z axis at the end", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--goals", type=int, default=200)
    ap.add_argument("--slsqp", type=int, default=20, help="problems also solved by SLSQP")
    ap.add_argument("--scenes", type=int, default=100, help="obstacle scenes (0: skip)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path)
    ap.add_argument("--figure", type=Path, help="the z1 sweep's picture (PNG)")
    args = ap.parse_args(argv)

    import torch
    torch.set_num_threads(1)
    loaded = load_model(STORE, "lwr4-grasp")
    planner = Planner(loaded)
    rng = np.random.default_rng(args.seed)
    targets = pose_targets(planner, rng, args.goals)
    for _ in range(20):                                     # warm-up
        planner.plan_batch([PlanRequest(goal=tuple(targets[0]["goal"]), c=targets[0]["c"])])
    bullet = Bullet(planner.robot)
    try:
        result = {"model": loaded.ident, "turn_deg": list(TURN_DEG), "ik_seeds": IK_SEEDS,
                  "accuracy": accuracy(planner, bullet, targets, rng)}
    finally:
        bullet.close()
    result["accuracy"]["target_share"] = TARGET_PLANNED_SHARE
    result["accuracy"]["met"] = all(result["accuracy"][k]["share_of_reachable"] >= TARGET_PLANNED_SHARE
                                    for k in ("whole", "axis"))
    result["time"] = plan_times(planner, targets)
    result["slsqp"] = against_slsqp(planner, targets[:args.slsqp])
    if args.scenes:
        result["obstacles"] = with_obstacles(planner, args.scenes, args.seed)
    result["sweep"] = sweep(planner, args.figure)
    emit(result, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())

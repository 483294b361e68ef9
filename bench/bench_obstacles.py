"""Collision-free planning against random scenes, checked in PyBullet, side by side with SLSQP.

Scenes: for goals spread over the paper's workspace box (scene_goals; codes 0 and 1 alternating), the
obstacle-free plan is made first; then 1-10 obstacles (spheres, boxes and cylinders of 3-16 cm, random
orientations) are placed, at least one *on* the plan's path (centred within 2 cm of one of the arm
model's sphere centres at a waypoint in the middle of the motion) and the rest on it or *near* it
(surface 0-10 cm from the arm there). Obstacles that touch the arm at its start posture (2 cm), or
come within 5 cm of the goal, are drawn again: those would be refused whatever the planner (and are,
typed: tests/test_obstacles.py). Whether a way around exists is not known for every placement.

  ours:  Planner.plan_batch (decode, project, avoid, time-parametrize), one request at a time,
         timed against the obstacle-free plan of the same goal in the same run.
  check: PyBullet distances between the URDF's collision geometry and the obstacles along the motion
         (joint-space interpolation, 8 samples per waypoint interval): a plan is collision-free when
         none is below 0 (touching); also how many keep the 1 cm clearance.
  SLSQP: scipy.optimize.minimize(method="SLSQP", maxiter 200) on a subset of the scenes, from the same projected
         obstacle-free plan: minimise the M-norm distance to the decoded trajectory subject to the
         goal (equality), the joint bounds and, for every (waypoint, obstacle), the arm model's excess
         clearance e >= 0 (the smallest over the spheres: the same function as ours, swept-sphere
         margins included), with analytic gradients (the goal's Jacobian; for e the same first-order
         model as ours, n^T J_s); judged by the same certification, at the end and at the first
         iterate that passes it (SLSQP's best case).
  sim:   a few plans executed on the simulated arm with the scene as collision bodies: the contacts
         of collision-free plans and of the obstacle-free plan that ignored the scene.

    python -m bench.bench_obstacles [--scenes 100] [--slsqp 20] [--out bench/results/obstacles.json]
    python -m bench.bench_obstacles --slsqp 0 --sim 0 --only 33,57,77      # a few scenes of the same set
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from scipy.optimize import minimize

from atp.robot.spheres import arm_spheres
from atp.plan.clearance import BatchObstacles, certified_clearance, evaluate, interpolation
from atp.errors import AtpError
from atp.plan.obstacles import Obstacle
from atp.plan.planner import Planner, PlanRequest
from atp.plan.constraints import Constraints
from atp.learn.region import legacy_region
from atp.store import load_model
from bench.common import emit, slsqp_goal_problem

STORE = Path(__file__).resolve().parent.parent / "model_store"
TARGET_PLANNED_RATE = 0.95
TARGET_TIME_RATIO = 5.0
TARGET_SLSQP_SPEEDUP = 50.0
CLEARANCE_M = 0.01
CHECK_PER_INTERVAL = 8
CHECK_STEP_RAD = 0.02
ON_PATH_JITTER_M = 0.02
NEAR_GAP_M = (0.0, 0.10)
GOAL_KEEP_OUT_M = 0.05
START_KEEP_OUT_M = 0.02
SLSQP_MAX_ITER = 200


def scene_goals() -> np.ndarray:
    """The scenes' goals (G, 3) m: a 4 x 4 x 4 grid over the paper's workspace box, the task every bundled
    model plans (a fixed set, so that the scenes stay the same when the bundled model changes; the first
    model's goal region was this box)."""
    return legacy_region().grid(4)


def random_obstacle(rng, center, name) -> Obstacle:
    shape = rng.choice(["sphere", "box", "cylinder"])
    rpy = tuple(rng.uniform(-np.pi, np.pi, 3))
    if shape == "sphere":
        return Obstacle("sphere", tuple(center), radius=float(rng.uniform(0.03, 0.08)), name=name)
    if shape == "box":
        return Obstacle("box", tuple(center), half_extents=tuple(rng.uniform(0.015, 0.06, 3)), rpy=rpy, name=name)
    return Obstacle("cylinder", tuple(center), radius=float(rng.uniform(0.015, 0.05)),
                    height=float(rng.uniform(0.05, 0.16)), rpy=rpy, name=name)


def make_scene(rng, planner: Planner, arm, positions: np.ndarray, goal: np.ndarray, count: int,
               max_draws: int = 400) -> list[Obstacle] | None:
    """count obstacles on or near the arm's path of positions (T, D) (the first on it, the others on it
    or near it at even odds), each clear of the start posture and of the goal. None if the draws run out."""
    from atp.plan.clearance import goal_inside
    from atp.plan.obstacles import pack

    robot = planner.robot
    centers = arm.world_centers(robot.chain.joint_transforms(positions))          # (T, S, 3)
    t_count = len(positions)
    moving = np.flatnonzero(arm.joint >= 0)
    out: list[Obstacle] = []
    for _ in range(max_draws):
        if len(out) == count:
            return out
        t = int(rng.integers(t_count // 5, 4 * t_count // 5))
        s = int(rng.choice(moving))
        name = f"o{len(out)}"
        if len(out) == 0 or rng.random() < 0.5:
            ob = random_obstacle(rng, centers[t, s] + rng.normal(0, ON_PATH_JITTER_M, 3), name)
        else:
            d = rng.normal(size=3)
            d /= np.linalg.norm(d)
            probe = random_obstacle(rng, centers[t, s], name)
            gap = arm.radii[s] + float(pack([probe]).bound[0]) + rng.uniform(*NEAR_GAP_M)
            ob = random_obstacle(rng, centers[t, s] + d * gap, name)
        start_d, _ = certified_clearance(robot, arm, positions[:1][None], [[ob]], np.array([0.0]))
        if start_d[0] < START_KEEP_OUT_M or goal_inside([ob], goal, GOAL_KEEP_OUT_M) is not None:
            continue
        out.append(ob)
    return out if len(out) == count else None


def pybullet_distance(world, positions: np.ndarray, obstacles) -> float:
    """The URDF geometry's smallest distance (m) to the obstacles along the motion (PyBullet)."""
    world.set_scene(obstacles)
    best = np.inf
    # CHECK_PER_INTERVAL samples an interval, more where a joint steps farther than CHECK_STEP_RAD between them
    per = max(CHECK_PER_INTERVAL, int(np.ceil(np.abs(np.diff(positions, axis=0)).max() / CHECK_STEP_RAD)))
    for q in interpolation(len(positions), per) @ positions:
        world.set_joints(q)
        best = min(best, min(world.scene_distances(0.3).values()))
    return best


def slsqp_plan(planner: Planner, arm, xi_decoded: np.ndarray, xi0: np.ndarray, goal: np.ndarray, obstacles):
    """SLSQP on the same problem, from xi0 (T, D) (the projected obstacle-free plan). -> (xi, seconds, ok)."""
    robot = planner.robot
    t_count, dof = xi0.shape
    ref = xi_decoded[1:].ravel()
    obj, goal_c, goal_j, bounds = slsqp_goal_problem(robot, t_count, goal, ref)
    start = xi0[0]
    batch = BatchObstacles.of([list(obstacles)])
    n_obs = len(obstacles)

    def full(x):
        return np.vstack([start, x.reshape(t_count - 1, dof)])

    def coll(x):
        c = evaluate(robot, arm, batch, np.array([0]), np.array([CLEARANCE_M]), full(x)[None], buffer_m=np.inf,
                     subsamples=1)
        # constraint (n, o): the smallest e over the spheres
        val = np.full((t_count, n_obs), 1.0)
        arg = np.full((t_count, n_obs), -1)
        for k_ in np.argsort(-c.e):
            val[c.n[k_], c.o[k_]] = c.e[k_]
            arg[c.n[k_], c.o[k_]] = k_
        return val, arg, c

    cache = {}

    def coll_cached(x):
        """coll(x), kept for the last x: SLSQP asks for the value and the Jacobian at the same point."""
        key = x.tobytes()
        if key not in cache:
            cache.clear()
            cache[key] = coll(x)
        return cache[key]

    def coll_val(x):
        return coll_cached(x)[0][1:].ravel()

    def coll_jac(x):
        _, arg, c = coll_cached(x)
        jac = np.zeros(((t_count - 1) * n_obs, x.size))
        for n in range(1, t_count):
            for o in range(n_obs):
                k_ = arg[n, o]
                if k_ >= 0:
                    jac[(n - 1) * n_obs + o, (n - 1) * dof:n * dof] = c.jtv[k_]
        return jac

    def certified(x) -> tuple[bool, float, float]:
        xi = full(x)
        dist, _ = certified_clearance(robot, arm, xi[None], [list(obstacles)], np.array([CLEARANCE_M]))
        goal_err = float(np.linalg.norm(robot.fk(xi[-1]) - goal))
        return bool(dist[0] >= CLEARANCE_M - 1e-9 and goal_err < 1e-4), goal_err, float(dist[0])

    # SLSQP's best case: the time at which an iterate first passes the certification (the check itself
    # is not counted), whether or not SLSQP then calls itself converged
    first = {}
    paused = [0.0]

    def callback(xk):
        t = time.perf_counter()
        if "t" not in first and certified(xk)[0]:
            first["t"] = t - t0 - paused[0]
        paused[0] += time.perf_counter() - t

    t0 = time.perf_counter()
    res = minimize(obj, xi0[1:].ravel(), jac=True, method="SLSQP", bounds=bounds,
                   constraints=[{"type": "eq", "fun": goal_c, "jac": goal_j},
                                {"type": "ineq", "fun": coll_val, "jac": coll_jac}],
                   options={"maxiter": SLSQP_MAX_ITER, "ftol": 1e-10}, callback=callback)
    seconds = time.perf_counter() - t0 - paused[0]
    ok, goal_err, dist = certified(res.x)
    return {"slsqp_ms": seconds * 1e3, "slsqp_first_feasible_ms": first["t"] * 1e3 if "t" in first else None,
            "slsqp_success": ok, "slsqp_converged": bool(res.success), "slsqp_message": str(res.message),
            "slsqp_iterations": int(res.nit), "slsqp_goal_error_m": goal_err, "slsqp_min_clearance_m": dist}


# The obstacle counts the results are split by (inclusive ranges).
OBSTACLE_COUNT_BINS = ((1, 3), (4, 6), (7, 10))


def scene_request(goal, c: int, obstacles) -> PlanRequest:
    """The benchmark's plan of a scene: goal (3,), code c, the obstacles named by their field in a request
    (`constraints.obstacles.k`, as the service names them), clearance CLEARANCE_M."""
    named = tuple(replace(o, field=f"constraints.obstacles.{k}") for k, o in enumerate(obstacles))
    return PlanRequest(goal=tuple(map(float, goal)), c=c, constraints=Constraints(obstacles=named,
                                                                                   clearance_m=CLEARANCE_M))


def percentile(values, q):
    return float(np.percentile(values, q)) if len(values) else None


def timed_plan(planner, req, repeats=1):
    best = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = planner.plan_batch([req])[0]
        dt = time.perf_counter() - t0
        best = dt if best is None else min(best, dt)
    return out, best


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", type=int, default=100)
    ap.add_argument("--slsqp", type=int, default=20, help="scenes also solved by SLSQP")
    ap.add_argument("--sim", type=int, default=3, help="scenes also executed on the simulated arm")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--model-version", type=int, default=None,
                    help="the bundled model's version (default: the newest); its goal region sets the goals")
    ap.add_argument("--only", type=str, default=None, metavar="N,N,...",
                    help="plan only these scenes (numbers as in the rows; the others are drawn, not planned, so "
                         "the scenes are the same as in a full run with this seed)")
    ap.add_argument("--out", type=Path)
    args = ap.parse_args(argv)
    only = None if args.only is None else {int(n) for n in args.only.split(",")}

    import torch
    torch.set_num_threads(1)
    from atp_sim.world import World

    rng = np.random.default_rng(args.seed)
    loaded = load_model(STORE, "lwr4-grasp", args.model_version)
    planner = Planner(loaded)
    robot = planner.robot
    arm = arm_spheres(robot)
    goals = scene_goals()
    # warm-up: the first calls load numpy's linear algebra and fit nothing more (arm cached above)
    for _ in range(20):
        planner.plan_batch([PlanRequest(goal=tuple(goals[0]), c=1)])

    rows = []
    skipped = 0
    drawn = 0
    world = World(robot, with_objects=False)
    try:
        i = -1
        while drawn < args.scenes and i < 10 * args.scenes:
            i += 1
            goal = goals[rng.integers(len(goals))]
            c = i % 2
            free_req = PlanRequest(goal=tuple(goal), c=c)
            free, free_s = timed_plan(planner, free_req, repeats=3)
            if isinstance(free, AtpError):
                continue
            count = int(rng.integers(1, 11))
            obstacles = make_scene(rng, planner, arm, free.positions, goal, count)
            if obstacles is None:
                skipped += 1
                continue
            drawn += 1
            if only is not None and i not in only:
                continue
            req = scene_request(goal, c, obstacles)
            named = req.constraints.obstacles
            out, obs_s = timed_plan(planner, req, repeats=3)
            row = {"scene": i, "goal": goal.tolist(), "c": c, "obstacles": count, "free_ms": free_s * 1e3,
                   "obstacles_ms": obs_s * 1e3, "free_plan_bullet_m": pybullet_distance(world, free.positions, named),
                   "scene_obstacles": [o.to_dict() for o in named]}
            if isinstance(out, AtpError):
                row.update(success=False, code=out.code, field=out.field, message=out.message)
            else:
                row.update(success=True, goal_error_m=out.goal_error_m, min_clearance_m=out.min_clearance_m,
                           avoidance=out.avoidance,
                           bullet_m=pybullet_distance(world, out.positions, named),
                           within_limits=bool(robot.within_limits(out.positions).all()))
            row["_plan"] = (free, out, named)
            rows.append(row)
            print(f"scene {i}: {count} obstacles, {'ok' if row['success'] else row['code']}, "
                  f"{row['obstacles_ms']:.2f} ms vs {row['free_ms']:.2f} ms", file=sys.stderr)

        # SLSQP on the first scenes
        slsqp_rows = []
        for row in rows[:args.slsqp]:
            free, out, named = row["_plan"]
            goal = np.array(row["goal"])
            decoded = planner.decoder(goal[None], np.array([row["c"]]), np.zeros((1, planner.z_dim)))[0]
            from atp.plan.constraints import apply_start
            decoded = apply_start(decoded[None], planner.home[None])[0]
            sr = slsqp_plan(planner, arm, decoded, free.positions, goal, named)
            slsqp_rows.append({"scene": row["scene"], "obstacles": row["obstacles"], **sr,
                               "ours_ms": row["obstacles_ms"], "ours_success": row["success"]})
            print(f"slsqp scene {row['scene']}: {sr['slsqp_ms']:.0f} ms, first feasible "
                  f"{sr['slsqp_first_feasible_ms']} ms, {'ok' if sr['slsqp_success'] else 'failed'}", file=sys.stderr)
    finally:
        world.close()

    sim_runs = run_sim(robot, [r for r in rows if r["success"]][:args.sim])

    ok = [r for r in rows if r["success"]]
    refused = [r for r in rows if not r["success"]]
    colliding_successes = [r for r in ok if r["bullet_m"] <= 0.0]
    ratio_by_count = {}
    for lo, hi in OBSTACLE_COUNT_BINS:
        sel = [r for r in rows if lo <= r["obstacles"] <= hi]
        if sel:
            ratio_by_count[f"{lo}-{hi}"] = {
                "scenes": len(sel),
                "p50_ms": percentile([r["obstacles_ms"] for r in sel], 50),
                "free_p50_ms": percentile([r["free_ms"] for r in sel], 50),
                "ratio_p50": percentile([r["obstacles_ms"] for r in sel], 50) / percentile([r["free_ms"] for r in sel], 50)}
    obs_ms = [r["obstacles_ms"] for r in rows]
    free_ms = [r["free_ms"] for r in rows]
    result = {
        "scenes": len(rows),
        "scenes_skipped_no_placement": skipped,
        "planned_collision_free": len([r for r in ok if r["bullet_m"] > 0.0]),
        "planned_rate": len([r for r in ok if r["bullet_m"] > 0.0]) / max(1, len(rows)),
        "keeping_clearance_in_pybullet": len([r for r in ok if r["bullet_m"] >= CLEARANCE_M - 1e-3]),
        "typed_refusals": {"count": len(refused), "rate": len(refused) / max(1, len(rows)),
                           "codes": sorted({r["code"] for r in refused})},
        "colliding_successes": len(colliding_successes),
        "started_from": {k: sum(r.get("avoidance") == k for r in ok) for k in sorted({r.get("avoidance") for r in ok}, key=str)},
        "free_plans_colliding_in_pybullet": len([r for r in rows if r["free_plan_bullet_m"] <= 0.0]),
        "goal_error_m": {"max": max((r["goal_error_m"] for r in ok), default=None),
                         "median": percentile([r["goal_error_m"] for r in ok], 50)},
        "min_clearance_m": {"min": min((r["min_clearance_m"] for r in ok), default=None),
                            "bullet_min": min((r["bullet_m"] for r in ok), default=None)},
        "time_ms": {"obstacles_p50": percentile(obs_ms, 50), "obstacles_p99": percentile(obs_ms, 99),
                    "free_p50": percentile(free_ms, 50), "free_p99": percentile(free_ms, 99),
                    "ratio_p50": percentile(obs_ms, 50) / percentile(free_ms, 50),
                    "ratio_p99": percentile(obs_ms, 99) / percentile(free_ms, 99),
                    "by_obstacle_count": ratio_by_count},
        "slsqp": slsqp_summary(slsqp_rows),
        "sim": sim_runs,
        "targets": {"planned_rate": TARGET_PLANNED_RATE, "colliding_successes": 0, "time_ratio_p50": TARGET_TIME_RATIO,
                    "slsqp_speedup": TARGET_SLSQP_SPEEDUP},
        "rows": [{k: v for k, v in r.items() if k != "_plan"} for r in rows],
        "config": {"clearance_m": CLEARANCE_M, "check_samples_per_interval": CHECK_PER_INTERVAL, "seed": args.seed,
                   "arm_spheres": arm.count, "only": sorted(only) if only is not None else None},
    }
    emit(result, args.out)
    return 0


def slsqp_summary(rows: list[dict]) -> dict:
    """Success and time of both on the SLSQP scenes; speed-ups against SLSQP's full run and against its
    first feasible iterate (its best case), over the scenes both solved and over all."""
    both = [r for r in rows if r["slsqp_success"] and r["ours_success"]]
    out = {"scenes": len(rows), "success": sum(r["slsqp_success"] for r in rows),
           "converged": sum(r["slsqp_converged"] for r in rows),
           "ours_success": sum(r["ours_success"] for r in rows), "both_success": len(both),
           "p50_ms": percentile([r["slsqp_ms"] for r in rows], 50),
           "ours_p50_ms": percentile([r["ours_ms"] for r in rows], 50), "rows": rows}
    if rows:
        out["speedup_p50"] = out["p50_ms"] / out["ours_p50_ms"]
    if both:
        out["speedup_p50_both_solved_first_feasible"] = (
            percentile([r["slsqp_first_feasible_ms"] for r in both], 50) / percentile([r["ours_ms"] for r in both], 50))
        out["speedup_min_both_solved_first_feasible"] = min(r["slsqp_first_feasible_ms"] / r["ours_ms"] for r in both)
    return out


def run_sim(robot, rows) -> list[dict]:
    """Execute the planned and the obstacle-free plan of a few scenes on the simulated arm with the
    scene as collision bodies: contacts of each."""
    from atp_sim.config import SimConfig
    from atp_sim.controller import Controller

    out = []
    cfg = SimConfig(robot="lwr4", realtime=False, with_objects=False)
    with Controller(cfg) as ctl:
        for r in rows:
            free, plan, named = r["_plan"]
            ctl.set_scene(list(named))
            entry = {"scene": r["scene"]}
            for label, p in (("collision_free_plan", plan), ("plan_that_ignored_the_scene", free)):
                ctl.reset()
                rep = ctl.execute({"positions": p.positions.tolist(), "velocities": p.velocities.tolist(),
                                   "time_from_start": p.time_from_start.tolist()}, timeout=120)
                entry[label] = {"contacts": len(rep["contacts"]),
                                "bodies": sorted({c["body"] for c in rep["contacts"]}),
                                "deepest_m": max((c["depth_m"] for c in rep["contacts"]), default=0.0),
                                "final_goal_error_m": rep["final_goal_error_m"]}
            out.append(entry)
    return out


if __name__ == "__main__":
    sys.exit(main())

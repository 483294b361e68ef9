"""Settings of the obstacle avoidance side by side, on bench_obstacles' scenes, alternated scene by scene.

The scenes are bench_obstacles' (same seed, same generator, same obstacle-free plans); each is planned by
atp.avoidance.avoid under every variant in turn, so that the machine's load (timings here move 2-3x)
falls on all of them alike. A variant is a comma-separated list of atp.avoidance constants,
`NAME=value` (atp.parallel_kernels' as `parallel_kernels.NAME=value`); "" is the code as it is. No PyBullet check here (bench_obstacles does that): success is the
planner's own certification.

    python -m bench.avoidance_variants "" "GOAL_POSTURE_TRACKS=6,GOAL_POSTURES=6" "SAMPLED_EXTENSIONS=0" \
        [--scenes 100] [--out bench/results/avoidance_variants.json]
"""

from __future__ import annotations

import argparse
import ast
import sys
import time
from pathlib import Path

import numpy as np

import atp.avoidance as av
from atp.arm_spheres import arm_spheres
from atp.constants import GOAL_TOLERANCE_M, JOINT_LIMIT_MARGIN_RAD
from atp.errors import AtpError
from atp.planner import Planner, PlanRequest
from atp.projection import Constraints
from atp.region import GoalRegion
from atp.store import load_model
from bench.bench_obstacles import CLEARANCE_M, STORE, make_scene
from bench.common import emit


def scenes(planner: Planner, count: int, seed: int) -> list[dict]:
    """bench_obstacles' scenes: the same draws in the same order."""
    rng = np.random.default_rng(seed)
    arm = arm_spheres(planner.robot)
    goals = GoalRegion.from_manifest(planner.loaded.manifest).grid(4)
    out = []
    i = -1
    while len(out) < count and i < 10 * count:
        i += 1
        goal = goals[rng.integers(len(goals))]
        free = planner.plan_batch([PlanRequest(goal=tuple(goal), c=i % 2)])[0]
        if isinstance(free, AtpError):
            continue
        n = int(rng.integers(1, 11))
        obstacles = make_scene(rng, planner, arm, free.positions, goal, n)
        if obstacles is not None:
            out.append({"scene": i, "goal": goal, "obstacles": obstacles, "free": free.positions})
    return out


MODULES = {"parallel_kernels": av.parallel_kernels}


def parse(variant: str) -> dict:
    """"NAME=value,..." -> {(module, NAME): value}; a name is atp.avoidance's, or "parallel_kernels.NAME"."""
    out = {}
    for item in filter(None, variant.split(",")):
        name, value = item.split("=", 1)
        mod_name, _, const = name.rpartition(".")
        mod = MODULES.get(mod_name, av) if mod_name else av
        if (mod_name and mod_name not in MODULES) or not hasattr(mod, const):
            raise SystemExit(f"no constant {name} (atp.avoidance's, or parallel_kernels.NAME)")
        out[(mod, const)] = type(getattr(mod, const))(ast.literal_eval(value))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("variants", nargs="+")
    ap.add_argument("--scenes", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path)
    args = ap.parse_args(argv)
    import torch
    torch.set_num_threads(1)
    planner = Planner(load_model(STORE, "lwr4-grasp"))
    robot, arm = planner.robot, arm_spheres(planner.robot)
    variants = [parse(v) for v in args.variants]
    defaults = {k: getattr(*k) for v in variants for k in v}
    rows = {v: [] for v in args.variants}
    for s in scenes(planner, args.scenes, args.seed):
        obs = list(s["obstacles"])
        cons = Constraints(obstacles=tuple(obs), clearance_m=CLEARANCE_M)
        for name, v in zip(args.variants, variants):
            for (mod, k), x in {**defaults, **v}.items():
                setattr(mod, k, x)
            t0 = time.perf_counter()
            r = av.avoid(robot, arm, s["free"][None], s["goal"][None], [cons], [obs], np.array([CLEARANCE_M]), [[]],
                         GOAL_TOLERANCE_M, JOINT_LIMIT_MARGIN_RAD)[0]
            rows[name].append({"scene": s["scene"], "obstacles": len(obs), "success": r.success, "start": r.start,
                               "ms": (time.perf_counter() - t0) * 1e3})
        for (mod, k), x in defaults.items():
            setattr(mod, k, x)
    summary = {}
    for name, rs in rows.items():
        ms = [r["ms"] for r in rs]
        starts = {}
        for r in rs:
            if r["success"]:
                starts[r["start"]] = starts.get(r["start"], 0) + 1
        summary[name or "as is"] = {"success": sum(r["success"] for r in rs), "scenes": len(rs),
                                    "p50_ms": float(np.median(ms)), "p90_ms": float(np.percentile(ms, 90)),
                                    "started_from": starts}
        print(f"{name or 'as is'}: {summary[name or 'as is']}", file=sys.stderr)
    emit({"variants": summary, "rows": rows, "config": {"seed": args.seed, "scenes": args.scenes}}, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())

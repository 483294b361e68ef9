"""Settings of the obstacle avoidance side by side, on bench_obstacles' scenes, alternated scene by scene.

The scenes are bench_obstacles' (same seed, same generator, same obstacle-free plans). Each is planned
whole (Planner.plan_batch, as bench_obstacles times it) under every variant in turn, in `--rounds` rounds
whose order of variants is reversed every other round (the variant run first in a row was measured ~4 %
slower), each plan the best of two calls, a scene's time the best of its rounds; the obstacle-free plan of
the same goal is timed in the same loop. A variant is a comma-separated list of atp.plan.avoidance constants,
`NAME=value` (atp.kernels.parallel' and atp.plan.projection's as `parallel_kernels.NAME=value`,
`projection.NAME=value`); "" is the code as it is. Reported:
p50, p90 and mean, the p50 against the obstacle-free p50, the median per-scene time ratio to the first
variant, the p50 by obstacle count, and how many plans came from which start or were refused. No PyBullet check here
(bench_obstacles does that): success is the planner's own certification.

    python -m bench.avoidance_variants "" "GOAL_POSTURE_TRACKS=6,GOAL_POSTURES=6" "SAMPLED_EXTENSIONS=0" \
        [--scenes 100] [--seed 0] [--rounds 4] [--out bench/results/experiments/avoidance_variants.json]
"""

from __future__ import annotations

import argparse
import ast
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

import atp.plan.avoidance as av
import atp.plan.clearance
import atp.plan.projection
import atp.plan.starts
from atp.robot.spheres import arm_spheres
from atp.errors import AtpError
from atp.plan.planner import Planner, PlanRequest

from atp.store import load_model
from bench.bench_obstacles import OBSTACLE_COUNT_BINS, STORE, make_scene, scene_goals, scene_request
from bench.common import emit


def scenes(planner: Planner, count: int, seed: int) -> list[dict]:
    """bench_obstacles' scenes: the same draws in the same order."""
    rng = np.random.default_rng(seed)
    arm = arm_spheres(planner.robot)
    goals = scene_goals()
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


MODULES = {"parallel_kernels": av.parallel_kernels, "projection": atp.plan.projection}
# The obstacle stage's modules: a bare NAME is set in each of them that has it (they import each other's
# constants by name).
STAGE_MODULES = (av, atp.plan.starts, atp.plan.clearance)


def parse(variant: str) -> dict:
    """"NAME=value,..." -> {(module, NAME): value}; a name is the obstacle stage's (atp.plan.avoidance,
    starts, clearance), or "parallel_kernels.NAME", "projection.NAME"."""
    out = {}
    for item in filter(None, variant.split(",")):
        name, value = item.split("=", 1)
        mod_name, _, const = name.rpartition(".")
        mods = [MODULES[mod_name]] if mod_name in MODULES else [] if mod_name else STAGE_MODULES
        mods = [m for m in mods if hasattr(m, const)]
        if not mods:
            raise SystemExit(f"no constant {name} (atp.plan.avoidance's, starts', clearance's, or "
                             f"parallel_kernels.NAME, projection.NAME)")
        for mod in mods:
            out[(mod, const)] = type(getattr(mod, const))(ast.literal_eval(value))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("variants", nargs="+")
    ap.add_argument("--scenes", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--out", type=Path)
    args = ap.parse_args(argv)
    import torch
    torch.set_num_threads(1)
    planner = Planner(load_model(STORE, "lwr4-grasp"))
    variants = [parse(v) for v in args.variants]
    defaults = {k: getattr(*k) for v in variants for k in v}
    requests, frees, numbers = [], [], []
    for s in scenes(planner, args.scenes, args.seed):
        numbers.append(s["scene"])
        requests.append(scene_request(s["goal"], s["scene"] % 2, s["obstacles"]))
        frees.append(PlanRequest(goal=requests[-1].goal, c=requests[-1].c))
    n = len(requests)
    ms = np.full((len(variants), args.rounds, n), np.inf)
    free_ms = np.full((args.rounds, n), np.inf)
    outcome: list[list[str]] = [[""] * n for _ in variants]
    for r in range(args.rounds):
        order = list(range(len(variants)))[::(-1 if r % 2 else 1)]
        for i in range(n):
            for _ in range(2):
                t0 = time.perf_counter()
                planner.plan_batch([frees[i]])
                free_ms[r, i] = min(free_ms[r, i], (time.perf_counter() - t0) * 1e3)
            for k in order:
                for (mod, name), x in {**defaults, **variants[k]}.items():
                    setattr(mod, name, x)
                for _ in range(2):
                    t0 = time.perf_counter()
                    out = planner.plan_batch([requests[i]])[0]
                    ms[k, r, i] = min(ms[k, r, i], (time.perf_counter() - t0) * 1e3)
                outcome[k][i] = out.code if isinstance(out, AtpError) else out.avoidance
        for (mod, name), x in defaults.items():
            setattr(mod, name, x)
    best, free_p50 = ms.min(axis=1), float(np.median(free_ms.min(axis=0)))
    counts = [len(r.constraints.obstacles) for r in requests]
    summary = {}
    for k, name in enumerate(args.variants):
        t = best[k]
        summary[name or "as is"] = {
            "p50_ms": float(np.median(t)), "p90_ms": float(np.percentile(t, 90)), "mean_ms": float(t.mean()),
            "p50_against_free_p50": float(np.median(t)) / free_p50,
            "per_scene_ratio_to_first": float(np.median(t / best[0])),
            "p50_ms_by_obstacles": {f"{lo}-{hi}": float(np.median([t[i] for i in range(n) if lo <= counts[i] <= hi]))
                                    for lo, hi in OBSTACLE_COUNT_BINS if any(lo <= c <= hi for c in counts)},
            "p50_ms_per_round": [float(np.median(ms[k, r])) for r in range(args.rounds)],
            "outcomes": dict(Counter(outcome[k]).most_common())}
        print(f"{name or 'as is'}: {summary[name or 'as is']}", file=sys.stderr)
    rows = [{"scene": numbers[i], "obstacles": counts[i], "free_ms": float(free_ms[:, i].min()),
             **{(name or "as is"): {"ms": float(best[k, i]), "outcome": outcome[k][i]}
                for k, name in enumerate(args.variants)}} for i in range(n)]
    emit({"variants": summary, "free_p50_ms": free_p50, "rows": rows,
          "config": {"seed": args.seed, "scenes": args.scenes, "rounds": args.rounds}}, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())

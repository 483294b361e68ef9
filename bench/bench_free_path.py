"""Obstacle-free plans must not get slower: this tree against another git revision, interleaved.

The base revision is exported (`git archive`) into a temporary folder and imported from there; both
run the same timing in alternating subprocesses (the machine's load moves timings 2-3x, so each
figure is the 10th percentile of many calls, and the runs alternate): Planner.plan_batch of one
request (8 goals), of 64 at once, and one plan through the service's request translation and reply.

    python -m bench.bench_free_path [--base main] [--rounds 3] [--out bench/results/experiments/free_path.json]

With `--obstacles RESULT.json` (a bench_obstacles result: its rows carry the scenes' goals and
obstacles) the same alternation times plans *with* obstacles instead: each scene planned once per run by
Planner.plan_batch, per scene the best of the runs; the summary compares the scenes both plan (the
median per-scene ratio), p50/p99, and the times of the scenes only one of them plans or refuses.

    python -m bench.bench_free_path --base 63a1d7c --obstacles bench/results/obstacles.json \
        --out bench/results/experiments/obstacles_against_base.json
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from bench.common import emit

ROOT = Path(__file__).resolve().parents[1]

TIMING = r'''
import json, time
import numpy as np
import torch
torch.set_num_threads(1)
from pathlib import Path
from atp.plan.planner import PlanRequest
from atp_client.wire import PlanQuery
from atp_service.registry import ModelRegistry
from atp_service.translate import expand, plan_reply
reg = ModelRegistry(Path(STORE)); reg.scan(); entry = reg.resolve(None, None); pl = entry.planner
rng = np.random.default_rng(0)
goals = [tuple(map(float, g)) for g in rng.uniform([-0.1, -0.72, 0.08], [0.1, -0.58, 0.32], (64, 3))]
q = PlanQuery.model_validate({"goal": [0, -0.7, 0.2], "c": 1})
def p10(f, n):
    for _ in range(20): f()
    ts = []
    for _ in range(n):
        t0 = time.perf_counter(); f(); ts.append(time.perf_counter() - t0)
    return float(np.percentile(ts, 10)) * 1e3
def single():
    for g in goals[:8]: pl.plan_batch([PlanRequest(goal=g, c=1)])
def batch(): pl.plan_batch([PlanRequest(goal=g, c=1) for g in goals])
def wire():
    reqs = expand(q, entry); r = pl.plan_batch(reqs)[0]; plan_reply(r, reqs[0], entry, 0, 1, "x", {})
print(json.dumps({"single_ms": p10(single, 200) / 8, "batch64_ms": p10(batch, 40), "wire_one_ms": p10(wire, 300)}))
'''

OBSTACLE_TIMING = r'''
import json, time
import numpy as np
import torch
torch.set_num_threads(1)
from pathlib import Path
from atp.errors import AtpError
from atp.plan.obstacles import Obstacle
from atp.plan.planner import Planner, PlanRequest
from atp.plan.constraints import Constraints
from atp.store import load_model
src = json.loads(Path(SCENES).read_text())
pl = Planner(load_model(Path(STORE), "lwr4-grasp"))
for _ in range(20): pl.plan_batch([PlanRequest(goal=(0.0, -0.7, 0.2), c=1)])
rows = []
for r in src["rows"]:
    obs = tuple(Obstacle(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in o.items()},
                         field=f"constraints.obstacles.{n}") for n, o in enumerate(r["scene_obstacles"]))
    req = PlanRequest(goal=tuple(r["goal"]), c=r["c"],
                      constraints=Constraints(obstacles=obs, clearance_m=src["config"]["clearance_m"]))
    t0 = time.perf_counter(); out = pl.plan_batch([req])[0]; ms = (time.perf_counter() - t0) * 1e3
    rows.append({"scene": r["scene"], "ms": ms, "planned": not isinstance(out, AtpError)})
print(json.dumps({"rows": rows}))
'''


def _run(src: Path, timing: str = TIMING, scenes: Path | None = None) -> dict:
    paths = [src, src / "service", src / "client", src / "sim_harness"]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(map(str, paths)), OMP_NUM_THREADS="1",
               OPENBLAS_NUM_THREADS="1")
    code = timing.replace("STORE", repr(str(ROOT / "model_store"))).replace("SCENES", repr(str(scenes)))
    out = subprocess.run([sys.executable, "-c", code], env=env, cwd=tempfile.gettempdir(), capture_output=True,
                         text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--base", default="main")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--obstacles", type=Path, default=None, metavar="RESULT.json",
                    help="time plans with the obstacles of this bench_obstacles result instead")
    ap.add_argument("--out", type=Path)
    args = ap.parse_args(argv)
    timing = TIMING if args.obstacles is None else OBSTACLE_TIMING
    scenes = None if args.obstacles is None else args.obstacles.resolve()
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp) / "base"
        base.mkdir()
        archive = subprocess.run(["git", "archive", args.base], cwd=ROOT, capture_output=True, check=True).stdout
        subprocess.run(["tar", "-x", "-C", str(base)], input=archive, check=True)
        runs = {"base": [], "this": []}
        for k in range(args.rounds):
            # alternate which goes first, so that an order effect shows as noise, not as a difference
            for name in (("base", "this") if k % 2 == 0 else ("this", "base")):
                runs[name].append(_run(base if name == "base" else ROOT, timing, scenes))
    if args.obstacles is not None:
        emit({"base": args.base, "scenes_from": str(args.obstacles), **_obstacle_summary(runs), "runs": runs}, args.out)
        return 0
    best = {k: {m: min(r[m] for r in v) for m in v[0]} for k, v in runs.items()}
    result = {"base": args.base, "best_ms": best,
              "ratio_this_over_base": {m: best["this"][m] / best["base"][m] for m in best["base"]}, "runs": runs}
    emit(result, args.out)
    return 0


def _obstacle_summary(runs: dict) -> dict:
    """Per scene the best time of each side's runs; compared over the scenes both plan."""
    import numpy as np

    best = {k: np.min([[r["ms"] for r in run["rows"]] for run in v], axis=0) for k, v in runs.items()}
    planned = {k: np.array([r["planned"] for r in v[0]["rows"]]) for k, v in runs.items()}
    scenes = np.array([r["scene"] for r in runs["this"][0]["rows"]])
    both = planned["base"] & planned["this"]
    out = {"planned": {k: int(v.sum()) for k, v in planned.items()}, "both_planned": int(both.sum()),
           "median_ratio_this_over_base_both_planned": float(np.median(best["this"][both] / best["base"][both])),
           "p50_ms": {k: float(np.median(v)) for k, v in best.items()},
           "p99_ms": {k: float(np.percentile(v, 99)) for k, v in best.items()},
           "p50_ms_both_planned": {k: float(np.median(v[both])) for k, v in best.items()}}
    for name, sel in (("only_this_plans", planned["this"] & ~planned["base"]),
                      ("only_base_plans", planned["base"] & ~planned["this"]),
                      ("both_refuse", ~planned["base"] & ~planned["this"])):
        out[name] = [{"scene": int(s), "this_ms": float(best["this"][i]), "base_ms": float(best["base"][i])}
                     for i, s in zip(np.flatnonzero(sel), scenes[sel])]
    return out


if __name__ == "__main__":
    sys.exit(main())

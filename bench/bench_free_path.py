"""Obstacle-free plans must not get slower: this tree against another git revision, interleaved.

The base revision is exported (`git archive`) into a temporary folder and imported from there; both
run the same timing in alternating subprocesses (the machine's load moves timings 2-3x, so each
figure is the 10th percentile of many calls, and the runs alternate): Planner.plan_batch of one
request (8 goals), of 64 at once, and one plan through the service's request translation and reply.

    python -m bench.bench_free_path [--base main] [--rounds 3] [--out bench/results/free_path.json]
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
from atp.planner import PlanRequest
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


def _run(src: Path) -> dict:
    paths = [src, src / "service", src / "client", src / "sim_harness"]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(map(str, paths)), OMP_NUM_THREADS="1",
               OPENBLAS_NUM_THREADS="1")
    code = TIMING.replace("STORE", repr(str(ROOT / "model_store")))
    out = subprocess.run([sys.executable, "-c", code], env=env, cwd=tempfile.gettempdir(), capture_output=True,
                         text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--base", default="main")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--out", type=Path)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp) / "base"
        base.mkdir()
        archive = subprocess.run(["git", "archive", args.base], cwd=ROOT, capture_output=True, check=True).stdout
        subprocess.run(["tar", "-x", "-C", str(base)], input=archive, check=True)
        runs = {"base": [], "this": []}
        for k in range(args.rounds):
            # alternate which goes first, so that an order effect shows as noise, not as a difference
            for name in (("base", "this") if k % 2 == 0 else ("this", "base")):
                runs[name].append(_run(base if name == "base" else ROOT))
    best = {k: {m: min(r[m] for r in v) for m in v[0]} for k, v in runs.items()}
    result = {"base": args.base, "best_ms": best,
              "ratio_this_over_base": {m: best["this"][m] / best["base"][m] for m in best["base"]}, "runs": runs}
    emit(result, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())

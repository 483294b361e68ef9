"""Training time of the paper configuration (4000 samples, 250 epochs, batch 100) against a bare loop
that trains plain MLPs of the same sizes on the same data, in the same run, same threads.

The bare loop: encoder (T*D -> 300 -> 200 -> 2Z+K+3) and decoder (Z+K+3 -> 200 -> 300 -> T*D), ReLU,
Adam (fused), an MSE loss on the reconstruction only, the same batches. Targets: ratio <= 1.5,
absolute < 60 s on this 2-core machine.

    python -m bench.bench_training [--epochs 250] [--threads 1] [--out bench/results/training.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from bench.common import emit
from atp.learn.augmentation import AugmentationConfig, augment
from atp.learn.demos import load_demonstrations
from atp.robot.kinematics import get_robot
from atp.learn.model import _mlp
from atp.learn.pipeline import build_model
from atp.learn.training import TrainConfig, train

DEMOS = Path(__file__).resolve().parent.parent / "model_store" / "demos" / "paper_grasps_lwr4.npz"
TARGET_RATIO = 1.5
TARGET_SECONDS = 60.0


def bare_loop(x: torch.Tensor, g: torch.Tensor, epochs: int, batch: int, seed: int) -> float:
    """Plain MLPs of the same sizes on the same (normalised) data. Returns seconds."""
    torch.manual_seed(seed)
    gen = torch.Generator().manual_seed(seed)
    n, width = x.shape
    enc = _mlp([width, 300, 200, 2 * 5 + 4 + 3])
    dec = _mlp([5 + 4 + 3, 200, 300, width])
    opt = torch.optim.Adam(list(enc.parameters()) + list(dec.parameters()), lr=1e-3, fused=True)
    steps = (n + batch - 1) // batch
    t0 = time.perf_counter()
    for _ in range(epochs):
        perm = torch.randperm(n, generator=gen)
        xe, ge = x[perm], g[perm]
        for b in range(steps):
            xb, gb = xe[b * batch:(b + 1) * batch], ge[b * batch:(b + 1) * batch]
            h = enc(xb)
            out = dec(torch.cat([h[:, :5], h[:, 10:14], gb], dim=1))
            loss = (out - xb).pow(2).sum(dim=1).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
    return time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--epochs", type=int, default=250)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=JSON",
                    help="override a TrainConfig field, e.g. --set goal_fk_std_m=null")
    ap.add_argument("--out", type=Path)
    args = ap.parse_args(argv)
    overrides = {k: json.loads(v) for k, v in (s.split("=", 1) for s in args.set)}
    robot = get_robot("lwr4")
    demos = load_demonstrations(DEMOS, robot)
    samples, goals, _ = augment(robot, demos.positions, AugmentationConfig(seed=0))
    cfg = TrainConfig(epochs=args.epochs, seed=0, threads=args.threads, **overrides)
    model = build_model(robot, samples.shape[1], goals, seed=0)
    torch.set_num_threads(args.threads)
    torch.set_flush_denormal(True)
    with torch.no_grad():
        x = model.normalizer.joints(torch.as_tensor(samples, dtype=torch.float32)).reshape(len(samples), -1)
        g = model.normalizer.goal(torch.as_tensor(goals, dtype=torch.float32))
    bare = bare_loop(x, g, args.epochs, cfg.batch_size, 0)
    t0 = time.perf_counter()
    hist = train(model, samples, goals, cfg, robot=robot)
    ours = time.perf_counter() - t0
    report = {
        "config": cfg.to_dict(), "epochs": args.epochs, "samples": len(samples), "batch": cfg.batch_size, "threads": args.threads,
        "atp_train_seconds": round(ours, 2), "bare_mlp_seconds": round(bare, 2), "ratio": round(ours / bare, 3),
        "targets": {"ratio": f"<= {TARGET_RATIO}", "seconds": f"< {TARGET_SECONDS}"},
        "met": {"ratio": ours / bare <= TARGET_RATIO, "seconds": ours < TARGET_SECONDS},
        "final_kl_continuous": [round(v, 3) for v in hist.kl_continuous[-1]],
    }
    emit(report, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())

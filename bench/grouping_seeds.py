"""Unsupervised grouping across seeds (issue 2, "Must show"): train the paper configuration with
several seeds and count how many put the two bottle demonstrations on one discrete code and the two
bag demonstrations on another; report informative continuous channels and the decoder goal error
(over the paper's workspace box, as before goal regions, and over each model's own goal region).

    python -m bench.grouping_seeds [--seeds 0 1 2 3 4] [--demos FILE] [--epochs 250] [--goal-perturbation hand_path]
        [--out FILE.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from bench.common import emit
from atp.learn.augmentation import GOAL_PERTURBATIONS, AugmentationConfig, kinds_augmentation
from atp.learn.demos import load_demonstrations
from atp.robot.kinematics import get_robot
from atp.learn.pipeline import evaluate, fit
from atp.learn.region import legacy_region
from atp.cli.train import GOAL_FK_STD_M
from atp.learn.kinds import find_kinds
from atp.learn.training import TrainConfig, motion_types_overrides

DEFAULT_DEMOS = Path(__file__).resolve().parent.parent / "model_store" / "demos" / "paper_grasps_lwr4.npz"


def run(demos_path: Path, seeds, epochs: int, overrides: dict, restarts: int = 1,
        goal_perturbation: str = "ramp", auto: bool = False) -> dict:
    """auto: --motion-types auto (the kinds found from the demonstrations; `overrides` come on top)."""
    robot = get_robot("lwr4")
    demos = load_demonstrations(demos_path, robot)
    kinds = find_kinds(robot, demos.positions) if auto else None
    if kinds is not None:
        overrides = {**motion_types_overrides(kinds.count, kinds_found=True), **overrides}
    several_goals = kinds_augmentation(goal_perturbation) if kinds is not None else {}
    rows = []
    for seed in seeds:
        result = fit(robot, demos, AugmentationConfig(seed=seed, goal_perturbation=goal_perturbation, **several_goals),
                     TrainConfig(epochs=epochs, seed=seed, **overrides), restarts=restarts, kinds=kinds)
        # Over the paper's workspace box, as the figures before goal regions were measured; and over the
        # model's own goal region (what its report now says).
        rep = evaluate(result, robot, demos, region=legacy_region())
        own = evaluate(result, robot, demos)["raw_goal_error_m"]
        row = {"seed": seed, "demo_codes": rep["demo_codes"], "paired_grouping": rep["paired_grouping"],
               "informative_channels": rep["informative_channels"], "kl_per_channel": rep["kl_per_channel"],
               "raw_goal_error_median_m": rep["raw_goal_error_m"]["median"],
               "raw_goal_error_max_m": rep["raw_goal_error_m"]["max"],
               "raw_goal_error_own_region_median_m": own["median"], "raw_goal_error_own_region_max_m": own["max"],
               "decoded_max_step_rad": rep["decoded_max_step_rad"], "final_loss": result.history.loss[-1],
               "final_recon": result.history.recon[-1], "restarts": result.restarts,
               "seconds": rep["training_seconds"]}
        print(json.dumps(row), file=sys.stderr, flush=True)
        rows.append(row)
    return {
        "demos": str(demos_path), "epochs": epochs, "overrides": overrides, "restarts": restarts,
        "motion_types_auto": auto,
        "kinds_found": None if kinds is None else kinds.to_dict(),
        "goal_perturbation": goal_perturbation, "runs": rows,
        "paired_grouping": f"{sum(r['paired_grouping'] for r in rows)} of {len(rows)}",
        "bottles_share_code": f"{sum(r['demo_codes'][0] == r['demo_codes'][1] for r in rows)} of {len(rows)}",
        "bags_share_code": f"{sum(r['demo_codes'][2] == r['demo_codes'][3] for r in rows)} of {len(rows)}",
        "informative_channels": [r["informative_channels"] for r in rows],
        "raw_goal_error_median_m": float(np.median([r["raw_goal_error_median_m"] for r in rows])),
        "raw_goal_error_own_region_median_m": float(np.median([r["raw_goal_error_own_region_median_m"] for r in rows])),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--demos", type=Path, default=DEFAULT_DEMOS)
    ap.add_argument("--epochs", type=int, default=250)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=JSON",
                    help="override a TrainConfig field, e.g. --set recon_std=0.05")
    ap.add_argument("--motion-types", default=None, metavar="auto|N",
                    help="as atp-train --motion-types: auto, or a capacity of ln N on I(xi; c), c learnt first")
    ap.add_argument("--goal-fk", action="store_true", help="as atp-train --goal-fk")
    ap.add_argument("--restarts", type=int, default=1, help="as atp-train --restarts")
    ap.add_argument("--goal-perturbation", choices=GOAL_PERTURBATIONS, default="ramp",
                    help="as atp-train --goal-perturbation")
    ap.add_argument("--out", type=Path)
    args = ap.parse_args(argv)
    auto = args.motion_types == "auto"
    overrides = motion_types_overrides(int(args.motion_types)) if args.motion_types not in (None, "auto") else {}
    if args.goal_fk:
        overrides.update(goal_fk_std_m=GOAL_FK_STD_M, goal_fk_prior=True)
    overrides.update({k: json.loads(v) for k, v in (s.split("=", 1) for s in args.set)})
    summary = run(args.demos, args.seeds, args.epochs, overrides, args.restarts, args.goal_perturbation, auto)
    emit(summary, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())

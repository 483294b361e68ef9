"""atp-train: demonstrations in, a new model version in the store, with a report beside it.

    atp-train DEMOS... --store DIR --name NAME --seed N [--epochs N] [--robot lwr4]
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

from tqdm import tqdm

from atp.augmentation import AugmentationConfig
from atp.constants import DEFAULT_NUM_SAMPLES, PAPER_EPOCHS
from atp.demos import load_many
from atp.errors import AtpError
from atp.kinematics import ROBOT_NAMES, get_robot
from atp.pipeline import evaluate, fit, report_to_tempdir, store_result
from atp.training import TrainConfig, motion_types_overrides

GOAL_FK_STD_M = 0.003


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="atp-train", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("demos", nargs="+", type=Path, help="demonstration files (.npz, .csv, .json)")
    ap.add_argument("--store", type=Path, required=True, help="model store folder")
    ap.add_argument("--name", required=True, help="model name; a new version is added")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--epochs", type=int, default=PAPER_EPOCHS)
    ap.add_argument("--samples", type=int, default=DEFAULT_NUM_SAMPLES, help="augmented trajectories")
    ap.add_argument("--robot", default="lwr4", choices=ROBOT_NAMES)
    ap.add_argument("--motion-types", type=int, default=None, metavar="N",
                    help="how many kinds of motion the demonstrations show (not in the paper): a capacity of "
                         "ln N on the mutual information of c, with c learnt first; default: the paper's objective")
    ap.add_argument("--restarts", type=int, default=1, metavar="N",
                    help="train N times on the same data (seeds SEED..SEED+N-1), keep the lowest final loss")
    ap.add_argument("--goal-fk", action="store_true",
                    help="add the goal term (not in the paper): -log N(FK(q_T); x_g, (3 mm)^2) on reconstructions "
                         "and on decodes of prior samples; halves the decoder's goal error, ~2x training time")
    ap.add_argument("--no-pictures", action="store_true", help="skip the report's PNGs")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    return ap


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        robot = get_robot(args.robot)
        demos = load_many(args.demos, robot)
        aug = AugmentationConfig(num_samples=args.samples, seed=args.seed)
        extra = dict(goal_fk_std_m=GOAL_FK_STD_M, goal_fk_prior=True) if args.goal_fk else {}
        if args.motion_types is not None:
            extra.update(motion_types_overrides(args.motion_types))
        cfg = TrainConfig(epochs=args.epochs, seed=args.seed, **extra)
        bar = tqdm(total=args.epochs * args.restarts, unit="epoch", disable=args.quiet, file=sys.stderr)

        def progress(epoch, total, stats):
            bar.update(1)
            bar.set_postfix_str(f"loss {stats['loss']:.1f} KL_c {stats['kl_c']:.2f} KL_z "
                                + " ".join(f"{v:.2f}" for v in stats["kl_z"]))

        result = fit(robot, demos, aug, cfg, progress=progress, restarts=args.restarts)
        bar.close()
        report = evaluate(result, robot, demos)
        pictures = None if args.no_pictures else report_to_tempdir(result, robot, demos, report)
        try:
            version, folder = store_result(args.store, args.name, result, robot, demos, args.demos, report, pictures)
        finally:
            if pictures is not None:
                shutil.rmtree(pictures, ignore_errors=True)
    except AtpError as e:
        print(f"atp-train: error: {e.message}", file=sys.stderr)
        return 2
    print(json.dumps({"model": f"{args.name}/v{version}", "path": str(folder),
                      "demo_codes": report["demo_codes"], "kl_per_channel": report["kl_per_channel"],
                      "informative_channels": report["informative_channels"],
                      "raw_goal_error_m": {k: report["raw_goal_error_m"][k] for k in ("median", "max")},
                      "training_seconds": report["training_seconds"]}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""atp-train: demonstrations in, a new model version in the store, with a report beside it.

    atp-train DEMOS... --store DIR --name NAME [--seed N] [--epochs N]
              [--robot lwr4 | iiwa | PATH.urdf] [--ee-link LINK] [--home Q1,...,QD] [--waypoints 50]
    atp-train BAG.mcap | BAG_FOLDER ... --topic /joint_states [--rest-s 0.5] --store DIR --name NAME ...

A rosbag2 bag (an .mcap file, or a folder with its metadata.yaml) holds one or more demonstrations: the
JointState messages of --topic, split where the arm rests at least --rest-s seconds.

The robot is a built-in name or any arm's URDF: the chain runs from the URDF's root link to --ee-link
(left out: the URDF's one obvious tip); joints off that chain (fingers, mimic joints) are ignored.
The model version holds a copy of the URDF and its meshes, its home posture (the demonstrations'
common start, or --home) and its goal region (where the augmented training goals went).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

from tqdm import tqdm

from atp.learn.augmentation import GOAL_PERTURBATIONS, AugmentationConfig, default_goal_std, kinds_augmentation
from atp.constants import (DEFAULT_NUM_SAMPLES, DEMO_START_TOLERANCE_RAD, GOAL_REGION_MARGIN_M, MAX_WAYPOINTS,
                           NUM_WAYPOINTS, PAPER_EPOCHS)
from atp.learn.demos import common_start, load_many
from atp.learn.rosbag import DEFAULT_REST_S, DEFAULT_TOPIC, REST_TOLERANCE_RAD, bag_files, is_bag
from atp.errors import AtpError, InvalidArgumentError
from atp.learn.evaluation import describe_jump
from atp.robot.kinematics import ROBOT_NAMES, resolve_robot, with_home
from atp.learn.pipeline import evaluate, fit, report_to_tempdir
from atp.store import store_result
from atp.learn.kinds import find_kinds
from atp.learn.training import TrainConfig, motion_types_overrides

GOAL_FK_STD_M = 0.003


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="atp-train", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("demos", nargs="+", type=Path, help="demonstration files (.npz, .csv, .json) or rosbag2 bags "
                                                        "(.mcap, or a folder with metadata.yaml)")
    ap.add_argument("--topic", default=DEFAULT_TOPIC, help=f"a bag's sensor_msgs/JointState topic (default {DEFAULT_TOPIC})")
    ap.add_argument("--rest-s", type=float, default=DEFAULT_REST_S, metavar="S",
                    help=f"in a bag, a rest of at least this long (every joint within {REST_TOLERANCE_RAD} rad) "
                         f"separates demonstrations (default {DEFAULT_REST_S} s)")
    ap.add_argument("--store", type=Path, required=True, help="model store folder")
    ap.add_argument("--name", required=True, help="model name; a new version is added")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--epochs", type=int, default=PAPER_EPOCHS)
    ap.add_argument("--samples", type=int, default=DEFAULT_NUM_SAMPLES, help="augmented trajectories")
    ap.add_argument("--robot", default="lwr4", metavar="NAME|PATH.urdf",
                    help=f"a built-in robot {ROBOT_NAMES} or a URDF file (default lwr4)")
    ap.add_argument("--ee-link", help="the chain's tip link in the URDF (default: its one obvious tip)")
    ap.add_argument("--robot-name", help="the robot's name in the model (default: the URDF's robot name)")
    ap.add_argument("--joint-limit", action="append", default=[], metavar="JOINT=LOWER:UPPER",
                    help="position limits (rad) for a joint whose URDF has none (continuous) or to narrow them")
    ap.add_argument("--velocity-limit", action="append", default=[], metavar="JOINT=RAD_PER_S",
                    help="velocity limit (rad/s) for a joint whose URDF has none")
    ap.add_argument("--home", help="the plans' start posture, D comma-separated radians (default: the "
                                   f"demonstrations' common start, within {DEMO_START_TOLERANCE_RAD} rad)")
    ap.add_argument("--waypoints", type=int, default=NUM_WAYPOINTS, metavar="T",
                    help=f"waypoints of the model's trajectories; demonstrations are resampled to it (default "
                         f"{NUM_WAYPOINTS}, the paper's)")
    ap.add_argument("--goal-margin-m", type=float, default=GOAL_REGION_MARGIN_M,
                    help=f"plan for goals this far from the nearest training goal (default {GOAL_REGION_MARGIN_M} m)")
    ap.add_argument("--goal-std-rad", help="sqrt of diag(Sigma_g): one value or D comma-separated (default: "
                                           "the paper's tuning for 7 joints, 0.15 on every joint otherwise)")
    ap.add_argument("--allow-missing-meshes", action="store_true",
                    help="store the model even if meshes the URDF names cannot be found (the simulator then "
                         "lacks them)")
    ap.add_argument("--motion-types", type=_motion_types, default=None, metavar="auto|N",
                    help="how many kinds of motion the demonstrations show (not in the paper): auto finds them "
                         "from the demonstrations (atp/learn/kinds.py) and teaches the codes them; N: a capacity "
                         "of ln N on the mutual information of c, with c learnt first; default: the paper's objective")
    ap.add_argument("--restarts", type=int, default=1, metavar="N",
                    help="train N times on the same data (seeds SEED..SEED+N-1), keep the lowest final loss")
    ap.add_argument("--goal-fk", action="store_true",
                    help="add the goal term (not in the paper): -log N(FK(q_T); x_g, (3 mm)^2) on reconstructions "
                         "and on decodes of prior samples; halves the decoder's goal error, ~2x training time")
    ap.add_argument("--goal-perturbation", choices=GOAL_PERTURBATIONS, default="ramp",
                    help="how augmentation moves a demonstration to other goals: ramp (the paper's M^-1 [0..dq_T]) or "
                         "hand_path (not in the paper: the hand's path shifted along the demonstration's own "
                         "progress, its orientation kept, postures by IK; see atp/learn/augmentation.py)")
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=JSON",
                    help="advanced: set a training field (atp.learn.training.TrainConfig), e.g. --set recon_std=0.01, "
                         "or an augmentation field (atp.learn.augmentation.AugmentationConfig) as augmentation.FIELD, "
                         "e.g. --set augmentation.neighbour_fraction=0.5")
    ap.add_argument("--no-pictures", action="store_true", help="skip the report's PNGs")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    return ap


AUGMENTATION_PREFIX = "augmentation."


def _settings(entries: list[str]) -> tuple[dict, dict]:
    """["FIELD=JSON", ...] -> ({TrainConfig field: value}, {AugmentationConfig field: value}); an
    augmentation field is written augmentation.FIELD. The seeds and the epochs have their own flags."""
    known = {name: "train" for name in set(TrainConfig.__dataclass_fields__) - {"epochs", "seed"}}
    known.update({AUGMENTATION_PREFIX + name: "augmentation"
                  for name in set(AugmentationConfig.__dataclass_fields__) - {"seed"}})
    out = {"train": {}, "augmentation": {}}
    for e in entries:
        name, sep, value = e.partition("=")
        if not sep or name not in known:
            raise InvalidArgumentError(f"--set {e!r}: FIELD=JSON with FIELD one of {sorted(known)}", field="set")
        try:
            out[known[name]][name.removeprefix(AUGMENTATION_PREFIX)] = json.loads(value)
        except json.JSONDecodeError:
            raise InvalidArgumentError(f"--set {e!r}: {value!r} is not JSON", field="set") from None
    return out["train"], out["augmentation"]


def _motion_types(text: str) -> int | str:
    if text == "auto":
        return text
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is neither auto nor a number of kinds") from None


def _floats(text: str, what: str) -> list[float]:
    try:
        return [float(v) for v in text.replace(" ", "").split(",")]
    except ValueError:
        raise InvalidArgumentError(f"--{what}: '{text}' is not comma-separated numbers", field=what) from None


def _named(entries: list[str], what: str, pair: bool) -> dict:
    """["JOINT=LO:HI", ...] or ["JOINT=V", ...] -> {joint: (lo, hi)} / {joint: v}."""
    out = {}
    for e in entries:
        name, sep, value = e.partition("=")
        try:
            if not sep or not name:
                raise ValueError
            if pair:
                lo, hi = value.split(":")
                out[name] = (float(lo), float(hi))
            else:
                out[name] = float(value)
        except ValueError:
            form = "JOINT=LOWER:UPPER" if pair else "JOINT=RAD_PER_S"
            raise InvalidArgumentError(f"--{what}: '{e}' is not {form}", field=what) from None
    return out


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if not 2 <= args.waypoints <= MAX_WAYPOINTS:
            raise InvalidArgumentError(f"--waypoints must be in 2..{MAX_WAYPOINTS}, got {args.waypoints}",
                                       field="waypoints")
        robot = resolve_robot(args.robot, ee_link=args.ee_link, name=args.robot_name,
                              joint_limits=_named(args.joint_limit, "joint-limit", True),
                              velocity_limits=_named(args.velocity_limit, "velocity-limit", False))
        demos = load_many(args.demos, robot, num_waypoints=args.waypoints, topic=args.topic, rest_s=args.rest_s)
        # The manifest records each file with its sha256: a bag folder is recorded as its MCAP files.
        sources = [f for p in args.demos for f in (bag_files(p) if is_bag(p) else [p])]
        home = _floats(args.home, "home") if args.home else common_start(demos)
        robot = with_home(robot, home)
        goal_std = _floats(args.goal_std_rad, "goal-std-rad") if args.goal_std_rad else default_goal_std(robot.dof)
        train_set, augmentation_set = _settings(args.set)
        kinds = find_kinds(robot, demos.positions) if args.motion_types == "auto" else None
        # with the kinds found, the kinds taught at several goals are augmented between their goals
        several_goals = kinds_augmentation(args.goal_perturbation) if kinds is not None else {}
        aug = AugmentationConfig(**{"num_samples": args.samples, "seed": args.seed,
                                    "goal_std_rad": goal_std[0] if len(goal_std) == 1 else tuple(goal_std),
                                    "goal_perturbation": args.goal_perturbation, **several_goals,
                                    **augmentation_set})
        extra = dict(goal_fk_std_m=GOAL_FK_STD_M, goal_fk_prior=True) if args.goal_fk else {}
        if kinds is not None:
            extra.update(motion_types_overrides(kinds.count, kinds_found=True))
        elif args.motion_types is not None:
            extra.update(motion_types_overrides(args.motion_types))
        extra.update(train_set)
        cfg = TrainConfig(epochs=args.epochs, seed=args.seed, **extra)
        bar = tqdm(total=args.epochs * args.restarts, unit="epoch", disable=args.quiet, file=sys.stderr)

        def progress(epoch, total, stats):
            bar.update(1)
            bar.set_postfix_str(f"loss {stats['loss']:.1f} KL_c {stats['kl_c']:.2f} KL_z "
                                + " ".join(f"{v:.2f}" for v in stats["kl_z"]))

        result = fit(robot, demos, aug, cfg, progress=progress, restarts=args.restarts,
                     goal_margin_m=args.goal_margin_m, kinds=kinds)
        bar.close()
        report = evaluate(result, robot, demos)
        pictures = None if args.no_pictures else report_to_tempdir(result, robot, demos, report)
        try:
            version, folder = store_result(args.store, args.name, result, robot, demos, sources, report, pictures,
                                           allow_missing_meshes=args.allow_missing_meshes)
        finally:
            if pictures is not None:
                shutil.rmtree(pictures, ignore_errors=True)
    except AtpError as e:
        print(f"atp-train: error: {e.message}", file=sys.stderr)
        return 2
    shape = report["decoded_max_step_over_z"]
    jump = describe_jump(shape, robot.joint_names)
    if jump is not None:
        print(f"atp-train: warning: {jump}", file=sys.stderr)
    print(json.dumps({"model": f"{args.name}/v{version}", "path": str(folder), "robot": robot.name,
                      "ee_link": robot.ee_link, "joint_names": list(robot.joint_names),
                      "home": [round(float(v), 4) for v in robot.home],
                      "goal_region_box_m": report["raw_goal_error_m"]["region_box_m"],
                      "demo_codes": report["demo_codes"], "kl_per_channel": report["kl_per_channel"],
                      "kinds_found": None if kinds is None else {"count": kinds.count, "kind_of_demo": list(kinds.kind)},
                      "informative_channels": report["informative_channels"],
                      "raw_goal_error_m": {k: report["raw_goal_error_m"][k] for k in ("median", "max")},
                      "decoded_max_step_over_z_rad": shape["max_rad"],
                      "training_seconds": report["training_seconds"]}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())

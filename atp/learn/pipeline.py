"""The training pipeline: demonstrations -> augmentation -> joint VAE -> evaluation (-> the model store:
atp.store.store_result)."""

from __future__ import annotations

import tempfile
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from atp.learn.augmentation import AugmentationConfig, augment
from atp.learn.demos import Demonstrations
from atp.errors import InvalidArgumentError
from atp.constants import GOAL_REGION_MARGIN_M, LATENT_DISCRETE
from atp.learn.evaluation import (SHAPE_CHECK_Z, decode_along_channels, decode_per_code, demo_latents, informative_channels,
                            largest_step, paired_grouping, raw_goal_errors)
from atp.robot.kinematics import Robot
from atp.learn.kinds import Kinds
from atp.learn.model import JointVAE, ModelConfig, Normalizer
from atp.learn.region import GoalRegion, region_from_goals
from atp.learn.training import TrainConfig, TrainHistory, train


@dataclass
class FitResult:
    model: JointVAE
    history: TrainHistory
    augmentation: AugmentationConfig
    training: TrainConfig
    region: GoalRegion                      # where the augmented training goals went
    restarts: list[dict] | None = None      # with fit(restarts > 1): seed and final loss of each
    kinds: Kinds | None = None              # with --motion-types auto: the kinds found, and the evidence


def build_model(robot: Robot, num_waypoints: int, goals: np.ndarray, seed: int, codes: int = LATENT_DISCRETE) -> JointVAE:
    torch.manual_seed(seed)
    norm = Normalizer((robot.lower + robot.upper) / 2, (robot.upper - robot.lower) / 2, goals.mean(0), goals.std(0))
    return JointVAE(ModelConfig(num_waypoints=num_waypoints, dof=robot.dof, latent_discrete=codes), norm)


def fit(robot: Robot, demos: Demonstrations, augmentation: AugmentationConfig, training: TrainConfig,
        progress=None, restarts: int = 1, goal_margin_m: float = GOAL_REGION_MARGIN_M,
        kinds: Kinds | None = None) -> FitResult:
    """Augment once, then train `restarts` times on the same data with training seeds seed, seed+1, ...
    and keep the run with the lowest final loss (the training objective: no labels involved). Measured
    in bench/grouping_seeds: runs that miss the paper's grouping end with a higher loss. The goal region
    is read off the augmented goals. kinds (atp.learn.kinds.find_kinds, with training.kind_weight): each
    sample's demonstration's kind is the kind term's target; the model gets at least as many codes."""
    if restarts < 1:
        raise InvalidArgumentError("restarts must be at least 1", field="restarts")
    samples, goals, which = augment(robot, demos.positions, augmentation, None if kinds is None else kinds.kind)
    sample_kinds = None if kinds is None else np.asarray(kinds.kind)[which]
    codes = LATENT_DISCRETE if kinds is None else max(LATENT_DISCRETE, kinds.count)
    region = region_from_goals(goals, margin_m=goal_margin_m, seed=augmentation.seed)
    best, record = None, []
    for i in range(restarts):
        cfg = replace(training, seed=training.seed + i)
        model = build_model(robot, demos.positions.shape[1], goals, cfg.seed, codes)
        history = train(model, samples, goals, cfg, progress=progress, robot=robot, kinds=sample_kinds)
        record.append({"seed": cfg.seed, "final_loss": round(history.loss[-1], 4)})
        if best is None or history.loss[-1] < best.history.loss[-1]:
            best = FitResult(model=model, history=history, augmentation=augmentation, training=cfg, region=region,
                             kinds=kinds)
    if restarts > 1:
        best.restarts = record
    return best


def evaluate(result: FitResult, robot: Robot, demos: Demonstrations, region: GoalRegion | None = None) -> dict:
    """The report's numbers (report.json). The decoder's goal error is measured on a grid of `region`
    (default: the model's own goal region)."""
    region = result.region if region is None else region
    lat = demo_latents(result.model, demos.positions)
    kl = result.history.kl_continuous[-1]
    grid = region.grid()
    decodes = decode_per_code(result.model, grid, range(result.model.config.latent_discrete))
    errs = raw_goal_errors(robot, decodes, grid)
    used = sorted(set(int(c) for c in lat["codes"]))
    used_errs = errs[used]
    return {
        "demo_labels": list(demos.labels),
        "demo_codes": [int(c) for c in lat["codes"]],
        "demo_c_probs": np.round(lat["c_probs"], 4).tolist(),
        "demo_z": np.round(lat["z"], 4).tolist(),
        "paired_grouping": bool(paired_grouping(lat["codes"])) if demos.count == 4 else None,
        "kl_per_channel": [round(float(v), 4) for v in kl],
        "kl_discrete": round(float(result.history.kl_discrete[-1]), 4),
        "informative_channels": informative_channels(kl),
        "raw_goal_error_m": {
            "over": f"{len(grid)} goals on a grid over the goal region ({region.source}), z = 0, the codes "
                    f"the demonstrations use ({used})",
            "region_box_m": np.round(region.box_m, 4).tolist(),
            "median": float(np.median(used_errs)),
            "max": float(used_errs.max()),
            "all_codes_median": float(np.median(errs)),
            "per_code_median": [float(v) for v in np.median(errs, axis=1)],
            "grid_m": np.round(grid, 4).tolist(),
            "per_goal_median_m": np.round(np.median(used_errs, axis=0), 5).tolist(),
        },
        # Largest joint change between two waypoints of any decode over the region (z = 0, every code):
        # a plausibility check (the demonstrations' is ~0.1 rad; a jump to another IK branch is ~3).
        "decoded_max_step_rad": round(largest_step(decodes)[0], 4),
        "decoded_max_step_over_z": _shape_check(result.model, grid),
        "training_seconds": round(result.history.seconds, 2),
        "restarts": result.restarts,
        "kinds_found": None if result.kinds is None else result.kinds.to_dict(),
    }


def _shape_check(model: JointVAE, grid: np.ndarray) -> dict:
    """The largest joint step of any decode over the region's grid, every code, each continuous channel
    at SHAPE_CHECK_Z (the others 0), and where it is: a decoder that jumps to another IK branch for some
    z shows here (z = 0 alone, `decoded_max_step_rad`, can look smooth)."""
    codes = range(model.config.latent_discrete)
    step, (c, channel, v, g, t, d) = largest_step(decode_along_channels(model, grid, codes))
    return {"max_rad": round(step, 4), "c": c, "channel": channel, "z": SHAPE_CHECK_Z[v],
            "goal_m": np.round(grid[g], 4).tolist(), "waypoint": t, "joint": d,
            "over": f"{len(grid)} grid goals, every code, each channel at {list(SHAPE_CHECK_Z)}"}


def report_to_tempdir(result: FitResult, robot: Robot, demos: Demonstrations, report: dict) -> Path:
    from atp.learn.report import write_pictures

    out = Path(tempfile.mkdtemp(prefix="atp-report-"))
    write_pictures(out, result, robot, demos, report)
    return out

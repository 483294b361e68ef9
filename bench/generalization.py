"""Generalization against ground truth (issue 11), side by side with DMP, ProMP and the projected
demonstration.

Ground truth: the teacher of the paper's demonstrations (`model_store/demos/make_paper_demos.py`,
key poses joined by minimum-jerk segments through IK) teaches each of the four styles at held-out
goals: the cell centres of a 5x5x5 grid over the box of the bundled model's goal region (its augmented
training goals' 2.5-97.5 percentiles, as `atp.learn.region` computes it) that the region contains (within
0.1 m of a training goal), none at a demonstration's goal. Styles the teacher cannot teach at a goal
are skipped and counted (bench/ground_truth.py: the teacher's procedure batched over the goals, ~5 min,
cached).

Every method gets the Cartesian goal and the style's training demonstration (ProMP: its type's two):
  atp:<variant>   c and z by encoding the demonstration, planned at the goal by the planner (projection
                  on), with the bundled model and with models trained here by `atp-train` with the
                  README's options (--seed, default 0, into a temporary store unless --store is given)
  dmp             movement_primitives.dmp.DMP fit to the demonstration in joint space (resampled to
                  100 Hz by a cubic spline: fit on the 50 waypoints alone it misses its own demo by
                  0.028 rad), goal configuration by position IK of the goal from the demo's last
                  configuration (atp.robot.ik.solve_ik)
  promp           movement_primitives.promp.ProMP fit to the type's two demonstrations, conditioned on
                  that goal configuration at the last step and on the demonstrations' start at the first
  projected_demo  the demonstration projected onto the goal (atp.plan.projection.project)
and, beyond the issue, references: dmp+orientation and projected_demo+orientation (the same, told the
demonstration's final hand orientation too) and hand_path_warp (the hand_path augmentation's rule
applied to the demonstration directly: what a perfect decoder of that augmentation would plan).
Metrics per (goal, style): joint RMS and end-effector path RMS to the ground truth, goal error,
largest joint step between waypoints, within the joint limits, time per plan (and its ratio to the
projection's, measured in the same run); medians and 90th percentiles, and the joint RMS median over
the pairs every method planned (the verdict: ATP's best against the best of the issue's baselines).

    python -m bench.generalization [--variants bundled,paper,...] [--store DIR] [--seed N] [--out FILE.json]
        [--figure FILE.png]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.interpolate import CubicSpline

from atp.learn.augmentation import AugmentationConfig, augment, hand_path_perturbations, progress_profile
from atp.learn.demos import load_demonstrations
from atp.robot.ik import solve_ik
from atp.robot.kinematics import Robot
from atp.plan.planner import PlanRequest, Planner
from atp.plan.constraints import Constraints
from atp.plan.projection import project
from atp.learn.region import GoalRegion, region_from_goals
from atp.store import list_versions, load_model
from bench.common import emit
from bench.ground_truth import STATUS_OK, ground_truth

ROOT = Path(__file__).resolve().parent.parent
DEMOS = ROOT / "model_store" / "demos" / "paper_grasps_lwr4.npz"
STORE = ROOT / "model_store"
BUNDLED = "lwr4-grasp"
RESULTS = ROOT / "bench" / "results"
GT_CACHE = RESULTS / "generalization_ground_truth.npz"
GRID_PER_AXIS = 5                  # of 5^3 = 125 cell centres, those inside the region
HELDOUT_MIN_DISTANCE_M = 0.01      # no held-out goal this close to a demonstration's goal
TARGET_IMPROVEMENT = 0.30          # ATP's median joint RMS at least 30 % below the best other method's
DEMO_DURATION_S = 3.0              # the teacher's motions: 2 s transfer + 1 s approach
DMP_RATE_HZ = 100.0
DMP_WEIGHTS_PER_DIM = 20
PROMP_WEIGHTS_PER_DIM = 20
IK_GOAL_TOL_M = 1e-5
# The demonstrations' types (the paper's order: two bottles, two bags) for ProMP's two demonstrations.
TYPE_OF_STYLE = (0, 0, 1, 1)
# ATP variants: the README's training options (atp-train flags; --seed, default 0). "bundled" is the store's model.
VARIANTS = {
    "paper": [],
    "motion_types_2": ["--motion-types", "2"],
    "goal_fk": ["--goal-fk"],
    "hand_path": ["--goal-perturbation", "hand_path", "--motion-types", "2", "--restarts", "2"],
    "auto": ["--motion-types", "auto", "--goal-fk"],
    "auto_hand_path": ["--goal-perturbation", "hand_path", "--motion-types", "auto", "--goal-fk"],
    # decoder fidelity: the reconstruction's std (normalised joint units; 0.03 is about 0.09 rad)
    "auto_hand_path_recon01": ["--goal-perturbation", "hand_path", "--motion-types", "auto", "--goal-fk",
                               "--set", "recon_std=0.01"],
    "auto_hand_path_recon005": ["--goal-perturbation", "hand_path", "--motion-types", "auto", "--goal-fk",
                                "--set", "recon_std=0.005"],
    # ... and the augmentation's smooth noise a tenth of the paper's (a = 0.001 rad^2)
    "auto_hand_path_quiet": ["--goal-perturbation", "hand_path", "--motion-types", "auto", "--goal-fk",
                             "--set", "augmentation.stomp_variance_rad2=0.001"],
    "auto_hand_path_quiet_recon01": ["--goal-perturbation", "hand_path", "--motion-types", "auto", "--goal-fk",
                                     "--set", "augmentation.stomp_variance_rad2=0.001", "--set", "recon_std=0.01"],
    "auto_hand_path_quiet_recon005": ["--goal-perturbation", "hand_path", "--motion-types", "auto", "--goal-fk",
                                      "--set", "augmentation.stomp_variance_rad2=0.001", "--set", "recon_std=0.005"],
    "auto_hand_path_quieter_recon01": ["--goal-perturbation", "hand_path", "--motion-types", "auto", "--goal-fk",
                                       "--set", "augmentation.stomp_variance_rad2=0.0003", "--set", "recon_std=0.01"],
}
DEFAULT_VARIANTS = ("bundled", "paper", "motion_types_2", "goal_fk", "hand_path", "auto", "auto_hand_path")
# The issue's baselines, and references beyond it: two that are also told the demonstration's final
# hand orientation (its goal configuration by IK of position and orientation; the projection holding
# the orientation): how much of a difference is the orientation alone; and the hand_path
# augmentation's rule applied to the demonstration directly: what a perfect decoder of it would give.
ISSUE_BASELINES = ("dmp", "promp", "projected_demo")
BASELINES = {
    "dmp": lambda robot, demos: DmpMethod(robot, demos),
    "promp": lambda robot, demos: PrompMethod(robot, demos),
    "projected_demo": lambda robot, demos: ProjectedDemoMethod(robot, demos),
    "dmp+orientation": lambda robot, demos: DmpMethod(robot, demos, orientation=True),
    "projected_demo+orientation": lambda robot, demos: ProjectedDemoMethod(robot, demos, orientation=True),
    "hand_path_warp": lambda robot, demos: HandPathWarpMethod(robot, demos),
}


# --- goals ---------------------------------------------------------------------------------------
def augmentation_from_manifest(manifest: dict) -> AugmentationConfig:
    a = {k: (tuple(v) if isinstance(v, list) else v) for k, v in manifest["augmentation"].items()}
    return AugmentationConfig(**a)


def goal_region(robot: Robot, demos: np.ndarray, manifest: dict) -> tuple[GoalRegion, str]:
    """The model's goal region and where it came from: the one its manifest carries (models trained
    since issue 8), else the one training computes (`atp.learn.region.region_from_goals`) over its augmented
    training goals, redrawn with the manifest's augmentation config (the bundled v1 predates regions;
    `GoalRegion.from_manifest` would give it the paper's smaller workspace box)."""
    if manifest.get("goal_region") is not None:
        region = GoalRegion.from_manifest(manifest)
        return region, f"the manifest's goal region ({region.source})"
    aug = augmentation_from_manifest(manifest)
    _, goals, _ = augment(robot, demos, aug)
    region = region_from_goals(goals, seed=aug.seed)
    return region, f"recomputed from the training augmentation ({region.source})"


def heldout_goals(region: GoalRegion, per_axis: int, demo_goals: np.ndarray) -> np.ndarray:
    """Cell centres of a per_axis^3 grid over the region's box that the region contains (within its
    margin of a training goal), none within HELDOUT_MIN_DISTANCE_M of a demonstration's goal (N, 3)
    -> (G, 3) m, x slowest, z fastest."""
    frac = (np.arange(per_axis) + 0.5) / per_axis
    axes = [lo + frac * (hi - lo) for lo, hi in np.asarray(region.box_m)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    dist = np.linalg.norm(grid[:, None] - demo_goals[None], axis=-1).min(axis=1)
    return grid[(dist > HELDOUT_MIN_DISTANCE_M) & np.asarray(region.contains(grid))]


# --- methods: each (style index, goal (3,)) -> trajectory (T, D) rad ---------------------------
def ik_goal(robot: Robot, goal: np.ndarray, demo: np.ndarray, orientation: bool = False) -> np.ndarray:
    """IK of the goal position from the demonstration's last configuration (D,); with `orientation`,
    the demonstration's final hand orientation too."""
    rot = robot.fk_pose(demo[-1])[:3, :3] if orientation else None
    q, err = solve_ik(robot, goal, rot, demo[-1])
    if err > IK_GOAL_TOL_M:
        raise RuntimeError(f"IK misses the goal by {err:.2e} m")
    return q


class DmpMethod:
    def __init__(self, robot: Robot, demos: np.ndarray, orientation: bool = False):
        from movement_primitives.dmp import DMP

        self.robot, self.demos, self.orientation = robot, demos, orientation
        t_count = demos.shape[1]
        self.times = np.linspace(0.0, DEMO_DURATION_S, t_count)
        dense_t = np.arange(0.0, DEMO_DURATION_S + 0.5 / DMP_RATE_HZ, 1.0 / DMP_RATE_HZ)
        self.dmps = []
        for demo in demos:
            dmp = DMP(n_dims=robot.dof, execution_time=DEMO_DURATION_S, dt=1.0 / DMP_RATE_HZ,
                      n_weights_per_dim=DMP_WEIGHTS_PER_DIM)
            dmp.imitate(dense_t, CubicSpline(self.times, demo)(dense_t))
            self.dmps.append(dmp)

    def __call__(self, i: int, goal: np.ndarray) -> np.ndarray:
        demo, dmp = self.demos[i], self.dmps[i]
        dmp.configure(start_y=demo[0], goal_y=ik_goal(self.robot, goal, demo, self.orientation))
        t, y = dmp.open_loop()
        return np.stack([np.interp(self.times, t, y[:, d]) for d in range(y.shape[1])], axis=1)


class PrompMethod:
    def __init__(self, robot: Robot, demos: np.ndarray):
        from movement_primitives.promp import ProMP

        self.robot, self.demos = robot, demos
        self.phase = np.linspace(0.0, 1.0, demos.shape[1])
        self.promps = {}
        for kind in sorted(set(TYPE_OF_STYLE)):
            members = [i for i, k in enumerate(TYPE_OF_STYLE) if k == kind]
            promp = ProMP(n_dims=robot.dof, n_weights_per_dim=PROMP_WEIGHTS_PER_DIM)
            promp.imitate(np.tile(self.phase, (len(members), 1)), demos[members])
            self.promps[kind] = promp

    def __call__(self, i: int, goal: np.ndarray) -> np.ndarray:
        demo = self.demos[i]
        cond = (self.promps[TYPE_OF_STYLE[i]].condition_position(ik_goal(self.robot, goal, demo), t=1.0)
                .condition_position(demo[0], t=0.0))
        return cond.mean_trajectory(self.phase)


class ProjectedDemoMethod:
    def __init__(self, robot: Robot, demos: np.ndarray, orientation: bool = False):
        self.robot, self.demos = robot, demos
        self.constraints = Constraints(hold_orientation=orientation)

    def __call__(self, i: int, goal: np.ndarray) -> np.ndarray:
        res = project(self.robot, self.demos[i][None], goal[None], self.constraints)[0]
        if res.error is not None:
            raise RuntimeError(res.error.message)
        return res.positions


class HandPathWarpMethod:
    """The hand_path augmentation's own rule applied to the demonstration (no model): the hand's path
    moved by s_t (goal - demo goal), its orientation kept, postures by IK from the demo's."""

    def __init__(self, robot: Robot, demos: np.ndarray):
        self.robot, self.demos = robot, demos
        self.profiles = progress_profile(robot.fk(demos))
        self.demo_goals = robot.fk(demos[:, -1])

    def __call__(self, i: int, goal: np.ndarray) -> np.ndarray:
        shift = (goal - self.demo_goals[i])[None]
        dxi, ok = hand_path_perturbations(self.robot, self.demos, np.array([i]), shift, self.profiles)
        if not ok[0]:
            raise RuntimeError("the hand path cannot be reached at this goal")
        return self.demos[i] + dxi[0]


class AtpMethod:
    def __init__(self, loaded, demos: np.ndarray):
        self.planner = Planner(loaded)
        self.codes = [self.planner.encode(d) for d in demos]

    def __call__(self, i: int, goal: np.ndarray) -> np.ndarray:
        enc = self.codes[i]
        out = self.planner.plan_batch([PlanRequest(goal=tuple(goal), c=enc["c"], z=tuple(enc["z"]))])[0]
        if not hasattr(out, "positions"):
            raise RuntimeError(out.message)
        return out.positions


# --- models ----------------------------------------------------------------------------------------
def train_variant(name: str, store: Path, demos_path: Path, log=sys.stderr, seed: int = 0):
    """The model of one README training option: `atp-train DEMOS --store STORE --name NAME --seed SEED
    FLAGS` (reused if STORE already holds it)."""
    from atp.cli.train import main as atp_train

    if not list_versions(store, name):
        argv = [str(demos_path), "--store", str(store), "--name", name, "--seed", str(seed), "--quiet", "--no-pictures",
                *VARIANTS[name]]
        print(f"training {name}: atp-train {' '.join(argv)}", file=log, flush=True)
        t0 = time.perf_counter()
        with contextlib.redirect_stdout(io.StringIO()):
            rc = atp_train(argv)
        if rc != 0:
            raise RuntimeError(f"atp-train failed for {name}")
        print(f"  {time.perf_counter() - t0:.0f} s", file=log, flush=True)
    return load_model(store, name)


# --- metrics -----------------------------------------------------------------------------------
def metrics(robot: Robot, traj: np.ndarray, truth: np.ndarray, goal: np.ndarray, seconds: float) -> dict:
    """traj, truth (T, D) rad; goal (3,) m."""
    ee, ee_truth = robot.fk(traj), robot.fk(truth)
    return {
        "joint_rms_rad": float(np.sqrt(np.mean((traj - truth) ** 2))),
        "ee_rms_m": float(np.sqrt(np.mean(np.sum((ee - ee_truth) ** 2, axis=1)))),
        "goal_error_m": float(np.linalg.norm(ee[-1] - goal)),
        "max_step_rad": float(np.abs(np.diff(traj, axis=0)).max()),
        "within_limits": bool(np.all(robot.within_limits(traj))),
        "ms": seconds * 1000.0,
    }


def summarize(rows: list[dict]) -> dict:
    out = {"pairs": len(rows), "failed": sum(r.get("error") is not None for r in rows)}
    ok = [r for r in rows if r.get("error") is None]
    for key in ("joint_rms_rad", "ee_rms_m", "goal_error_m", "max_step_rad", "ms"):
        v = np.array([r[key] for r in ok])
        out[key] = {"median": float(np.median(v)), "p90": float(np.percentile(v, 90))} if len(v) else None
    out["within_limits"] = f"{sum(r['within_limits'] for r in ok)} of {len(rows)}"
    return out


def run_method(fn, robot: Robot, gt: dict, method: str) -> list[dict]:
    rows = []
    for i, label in enumerate(gt["labels"]):
        for j, goal in enumerate(gt["goals"]):
            if gt["status"][i, j] != STATUS_OK:
                continue
            t0 = time.perf_counter()
            try:
                traj = fn(i, goal)
            except RuntimeError as e:
                rows.append({"style": label, "goal_index": j, "error": str(e)})
                continue
            rows.append({"style": label, "goal_index": j, "error": None,
                         **metrics(robot, traj, gt["positions"][i, j], goal, time.perf_counter() - t0)})
    print(f"  {method}: median joint RMS "
          f"{np.median([r['joint_rms_rad'] for r in rows if r['error'] is None]):.4f} rad", file=sys.stderr, flush=True)
    return rows


# --- figure ------------------------------------------------------------------------------------
def figure(path: Path, goals: np.ndarray, per_method: dict[str, list[dict]], per_axis: int) -> None:
    """One panel per method: the joint RMS to the ground truth (mean over the styles taught there) at
    each held-out goal; within a panel the four z layers side by side, x across and y up in each."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(per_method)
    ncol = 2
    nrow = (len(names) + ncol - 1) // ncol
    fig, axes = plt.subplots(nrow, ncol, figsize=(5.2 * ncol, 1.75 * nrow + 0.9), squeeze=False,
                             constrained_layout=True)
    vmax = max(np.percentile([r["joint_rms_rad"] for r in rows if r["error"] is None], 95)
               for rows in per_method.values())
    uniq = [np.unique(np.round(goals[:, a], 6)) for a in range(3)]
    width = per_axis * per_axis + per_axis - 1
    for ax, name in zip(axes.ravel(), names):
        img = np.full((per_axis, width), np.nan)
        acc: dict[int, list[float]] = {}
        for r in per_method[name]:
            if r["error"] is None:
                acc.setdefault(r["goal_index"], []).append(r["joint_rms_rad"])
        for j, vals in acc.items():
            ix, iy, iz = (int(np.searchsorted(uniq[a], round(goals[j, a], 6))) for a in range(3))
            img[per_axis - 1 - iy, iz * (per_axis + 1) + ix] = np.mean(vals)
        im = ax.imshow(img, cmap="viridis", vmin=0.0, vmax=vmax, aspect="equal")
        ok = [r["joint_rms_rad"] for r in per_method[name] if r["error"] is None]
        ax.set_title(f"{name}: median {np.median(ok):.3f}, p90 {np.percentile(ok, 90):.3f} rad", fontsize=9)
        ax.set_xticks([iz * (per_axis + 1) + (per_axis - 1) / 2 for iz in range(per_axis)])
        ax.set_xticklabels([f"z = {z:.2f} m" for z in uniq[2]], fontsize=7)
        ax.set_yticks([0, per_axis - 1])
        ax.set_yticklabels([f"y {uniq[1][-1]:.2f}", f"y {uniq[1][0]:.2f}"], fontsize=6)
        ax.tick_params(length=0)
    for ax in axes.ravel()[len(names):]:
        ax.axis("off")
    fig.colorbar(im, ax=axes.ravel().tolist(), shrink=0.6, label="joint RMS to the teacher (rad)")
    fig.suptitle(f"Joint RMS to the teacher's motion at {len(goals)} held-out goals (x from "
                 f"{uniq[0][0]:.2f} to {uniq[0][-1]:.2f} m across each z block; blank: no style taught there)",
                 fontsize=9)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


# --- the benchmark -------------------------------------------------------------------------------
def run(variants, store: Path | None, per_axis: int = GRID_PER_AXIS, cache: Path | None = GT_CACHE,
        figure_path: Path | None = None, seed: int = 0) -> dict:
    bundled = load_model(STORE, BUNDLED)
    robot = bundled.robot
    demos = load_demonstrations(DEMOS, robot).positions
    region, region_source = goal_region(robot, demos, bundled.manifest)
    box = np.asarray(region.box_m)
    goals = heldout_goals(region, per_axis, robot.fk(demos[:, -1]))
    gt = ground_truth(robot, goals, cache)
    status = gt["status"]
    taught = {label: int(np.sum(status[i] == STATUS_OK)) for i, label in enumerate(gt["labels"])}
    skipped = {label: {s: int(np.sum(status[i] == s)) for s in sorted(set(status[i])) if s != STATUS_OK}
               for i, label in enumerate(gt["labels"])}

    methods: dict = {}
    fit_ms = {}
    tmp = None
    if store is None and any(v != "bundled" for v in variants):
        tmp = tempfile.TemporaryDirectory(prefix="atp-generalization-")
        store = Path(tmp.name)
    try:
        for v in variants:
            loaded = bundled if v == "bundled" else train_variant(v, store, DEMOS, seed=seed)
            methods[f"atp:{v}"] = AtpMethod(loaded, demos)
    finally:
        if tmp is not None:
            tmp.cleanup()
    for name, make in BASELINES.items():
        t0 = time.perf_counter()
        methods[name] = make(robot, demos)
        fit_ms[name] = (time.perf_counter() - t0) * 1000.0

    per_method = {name: run_method(fn, robot, gt, name) for name, fn in methods.items()}
    summary = {name: summarize(rows) for name, rows in per_method.items()}
    # The pairs every method planned (a model refuses goals outside its own region; the hand-path warp
    # fails where IK cannot follow the path): medians over these compare like with like.
    done = [{(r["style"], r["goal_index"]) for r in rows if r["error"] is None} for rows in per_method.values()]
    common = set.intersection(*done)
    for name, rows in per_method.items():
        v = [r["joint_rms_rad"] for r in rows if (r["style"], r["goal_index"]) in common]
        summary[name]["joint_rms_rad_common_pairs"] = {"pairs": len(v), "median": float(np.median(v)),
                                                      "p90": float(np.percentile(v, 90))}
    base_ms = summary["projected_demo"]["ms"]["median"]
    for s in summary.values():
        s["ms_ratio_to_projection"] = s["ms"]["median"] / base_ms
    atp_names = [n for n in summary if n.startswith("atp:")]
    others = [n for n in summary if n in ISSUE_BASELINES]
    key = "joint_rms_rad_common_pairs"
    best_other = min(others, key=lambda n: summary[n][key]["median"])
    best_atp = min(atp_names, key=lambda n: summary[n][key]["median"]) if atp_names else None
    verdict = None
    if best_atp is not None:
        a, b = summary[best_atp][key]["median"], summary[best_other][key]["median"]
        verdict = {"over": f"the {len(common)} pairs every method planned", "best_atp": best_atp,
                   "best_other": best_other, "improvement": 1.0 - a / b,
                   "target": TARGET_IMPROVEMENT, "met": bool(1.0 - a / b >= TARGET_IMPROVEMENT)}
    if figure_path is not None:
        figure(figure_path, goals, per_method, per_axis)
    return {
        "goal_region_box_m": box.tolist(),
        "goal_region": region_source,
        "goals": len(goals), "goals_m": np.round(goals, 5).tolist(), "styles": gt["labels"], "taught_per_style": taught, "skipped_per_style": skipped,
        "pairs": int(np.sum(status == STATUS_OK)),
        "ground_truth_seconds": round(gt["seconds"], 1),
        "bundled_model": bundled.ident, "training_seed": seed,
        "variants": {v: (["(bundled)"] if v == "bundled" else VARIANTS[v]) for v in variants},
        "fit_ms": fit_ms,
        "summary": summary,
        "verdict": verdict,
        "rows": per_method,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--variants", default=",".join(DEFAULT_VARIANTS),
                    help=f"ATP variants, comma-separated, of: bundled, {', '.join(VARIANTS)}")
    ap.add_argument("--store", type=Path, default=None,
                    help="train the variants into (and reuse them from) this store; default: a temporary one")
    ap.add_argument("--per-axis", type=int, default=GRID_PER_AXIS)
    ap.add_argument("--cache", type=Path, default=GT_CACHE, help="ground-truth cache (.npz)")
    ap.add_argument("--out", type=Path)
    ap.add_argument("--figure", type=Path)
    ap.add_argument("--seed", type=int, default=0, help="atp-train --seed for the trained variants")
    args = ap.parse_args(argv)
    variants = [v for v in args.variants.split(",") if v]
    unknown = [v for v in variants if v != "bundled" and v not in VARIANTS]
    if unknown:
        ap.error(f"unknown variants {unknown}")
    import torch

    torch.set_num_threads(1)
    result = {"command": "python -m bench.generalization " + " ".join(sys.argv[1:] if argv is None else argv),
              **run(variants, args.store, args.per_axis, args.cache, args.figure, seed=args.seed)}
    rows = result.pop("rows")
    emit(result, None)
    if args.out:
        write_results(args.out, result, rows)
    return 0


ROW_COLUMNS = ("style", "goal_index", "joint_rms_rad", "ee_rms_m", "goal_error_m", "max_step_rad", "within_limits", "ms")


def write_results(path: Path, result: dict, rows: dict[str, list[dict]]) -> None:
    """The summary as indented JSON, the per-pair rows compactly: per method one list of
    [style index (into "styles"), goal index (into "goals_m"), metrics...] (ROW_COLUMNS, 4 significant
    digits, within_limits 0/1) and one of the failures."""
    styles = list(result["styles"])

    def compact(r):
        return [styles.index(r["style"]), r["goal_index"]] + [
            float(f"{r[k]:.4g}") if isinstance(r[k], float) else int(r[k]) for k in ROW_COLUMNS[2:]]
    table = {name: {"rows": [compact(r) for r in rs if r["error"] is None],
                    "failed": [[r["style"], r["goal_index"], r["error"]] for r in rs if r["error"] is not None]}
             for name, rs in rows.items()}
    body = json.dumps({**result, "row_columns": list(ROW_COLUMNS)}, indent=1)[:-2]
    lines = [f' "{name}": {json.dumps(t)}' for name, t in table.items()]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(body + ',\n "rows": {\n' + ",\n".join(lines) + "\n }\n}\n")


if __name__ == "__main__":
    sys.exit(main())

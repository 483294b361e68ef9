"""The family benchmark (issue 26): does a model trained on UNLABELED demonstrations of several kinds,
each taught at several goals (bench/family.py), plan better at held-out goals than simple baselines?

The demonstrations (every kind at each of its demo goals: 3 x 6) are written to a temporary folder and
ATP is trained on them by the real CLI, without their labels:
    atp-train DEMOS.npz --store TMP --name family --seed N --quiet --no-pictures TRAIN_ARGS
TRAIN_ARGS defaults to the README's recommended recipe, `--motion-types auto --goal-fk` (the number of kinds
found from the demonstrations; `--train-args` replaces it whole). At each held-out goal the teacher
could teach, for each kind, with the demonstration of that kind whose goal is nearest (the labels
pick it; the methods are told the kind, ATP only through that demonstration):
  atp           c and z by encoding that demonstration (`Planner.encode`), planned at the goal with
                projection on (`PlanRequest(goal, c, z)`); the targets' protocol. Reported beside it
                (atp_z_between, no target): the same c, z interpolated between the codes of the
                demonstrations on that c by the inverse squared distance of their goals to the goal
  warp_nearest  that demonstration projected onto the goal (atp.plan.projection.project)
  dmp           a DMP of that demonstration, goal configuration by position IK from its last one
  promp         a ProMP per kind fit to all that kind's demonstrations, conditioned on the IK goal
                configuration at the end and the start at the beginning
  blend_rule    the kind_blend augmentation's rule with no model: the 1 + AUTO_KIND_BLEND demonstrations of
                the kind nearest the goal, blended by inverse squared goal distance, projected onto the goal
                (reported beside ATP, no target: how much the model adds to the rule that made its data)
(bench/generalization.py's AtpMethod, ProjectedDemoMethod, DmpMethod and, for the per-kind fit, a
subclass of PrompMethod). Each is scored by its joint RMS (rad, over all waypoints and joints) to the
teacher's own trajectory there. Reported per method: median and p90 joint RMS, the medians per kind,
the goal error; the ratios of ATP's median to each baseline's (targets ATP_TARGET_RATIOS); and the
grouping: each demonstration's discrete code, whether the codes partition the demonstrations
exactly by kind, the number of codes used, the decoder's raw goal error over the held-out plans.

    python -m bench.bench_family [--train-args "..."] [--seeds 0 1 2] [--out bench/results/family.json]
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from atp.learn.augmentation import AUTO_KIND_BLEND, inverse_square_weights
from atp.plan.planner import PlanRequest
from atp.plan.projection import project
from atp.robot.kinematics import Robot, get_robot
from atp.store import load_model
from bench import family
from bench.common import emit
from bench.generalization import (PROMP_WEIGHTS_PER_DIM, AtpMethod, DmpMethod, ProjectedDemoMethod,
                                  PrompMethod, ik_goal, metrics)

MODEL_NAME = "family"
DEFAULT_TRAIN_ARGS = "--motion-types auto --goal-fk"
# ATP's median joint RMS over each baseline's, at most (the targets).
ATP_TARGET_RATIOS = {"warp_nearest": 0.7, "dmp": 0.7, "promp": 1.0}
BLEND_NEIGHBOURS = 1 + AUTO_KIND_BLEND   # the blend rule's demonstrations per plan (reported, no target)
MIN_GOAL_DISTANCE_M = 1e-6           # inverse-square weights: closer goals count as this far


# --- the baselines ---------------------------------------------------------------------------------
class KindPromp(PrompMethod):
    """PrompMethod with one ProMP per kind, fit to all that kind's demonstrations (kind_of (N,) ints):
    (demo index i, goal (3,) m) -> (T, D) rad, conditioned on the IK goal configuration from demo i's
    last one at the end and demo i's start at the beginning."""

    def __init__(self, robot: Robot, demos: np.ndarray, kind_of: np.ndarray):
        from movement_primitives.promp import ProMP

        self.robot, self.demos, self.kind_of = robot, demos, np.asarray(kind_of)
        self.phase = np.linspace(0.0, 1.0, demos.shape[1])
        self.promps = {}
        for kind in sorted(set(self.kind_of.tolist())):
            members = np.flatnonzero(self.kind_of == kind)
            promp = ProMP(n_dims=robot.dof, n_weights_per_dim=PROMP_WEIGHTS_PER_DIM)
            promp.imitate(np.tile(self.phase, (len(members), 1)), demos[members])
            self.promps[kind] = promp

    def __call__(self, i: int, goal: np.ndarray) -> np.ndarray:
        demo = self.demos[i]
        cond = (self.promps[int(self.kind_of[i])].condition_position(ik_goal(self.robot, goal, demo), t=1.0)
                .condition_position(demo[0], t=0.0))
        return cond.mean_trajectory(self.phase)


class BlendRule:
    """The kind_blend augmentation's rule with no model, given the labels: the BLEND_NEIGHBOURS
    demonstrations of demo i's kind nearest the goal blended with inverse-distance-squared weights of
    their goals, projected onto the goal. (demo index i, goal (3,) m) -> (T, D) rad."""

    def __init__(self, robot: Robot, demos: np.ndarray, kind_of: np.ndarray):
        self.robot, self.demos, self.kind_of = robot, demos, np.asarray(kind_of)
        self.goals = robot.fk(demos[:, -1])

    def __call__(self, i: int, goal: np.ndarray) -> np.ndarray:
        same = np.flatnonzero(self.kind_of == self.kind_of[i])
        dist = np.linalg.norm(self.goals[same] - goal, axis=1)
        near = same[np.argsort(dist)[:BLEND_NEIGHBOURS]]
        weights = inverse_square_weights(self.goals[near], goal, MIN_GOAL_DISTANCE_M)
        blend = np.tensordot(weights, self.demos[near], axes=1)
        res = project(self.robot, blend[None], goal[None])[0]
        if res.error is not None:
            raise RuntimeError(res.error.message)
        return res.positions


def baselines(robot: Robot, demos: np.ndarray, kind_of: np.ndarray) -> dict:
    """The baselines' planners: name -> (demo index, goal (3,) m) -> (T, D) rad."""
    return {"warp_nearest": ProjectedDemoMethod(robot, demos), "dmp": DmpMethod(robot, demos),
            "promp": KindPromp(robot, demos, kind_of), "blend_rule": BlendRule(robot, demos, kind_of)}


# --- the pairs --------------------------------------------------------------------------------------
def pairs(gt: dict, demo_goals: np.ndarray, kind_of: np.ndarray) -> list[dict]:
    """Every (kind, held-out goal) the teacher taught, with the demonstration of that kind nearest the
    goal: [{"kind", "goal_index", "demo"}]; demo_goals (N, 3) m, kind_of (N,) kind indices."""
    out = []
    for k, kind in enumerate(gt["kinds"]):
        members = np.flatnonzero(kind_of == k)
        for j, goal in enumerate(gt["goals"]):
            if gt["status"][k, j] != family.STATUS_OK:
                continue
            near = members[np.argmin(np.linalg.norm(demo_goals[members] - goal, axis=1))]
            out.append({"kind": kind, "kind_index": k, "goal_index": j, "demo": int(near)})
    return out


def score(robot: Robot, gt: dict, pair: dict, traj: np.ndarray, seconds: float) -> dict:
    """A plan (T, D) rad of one pair against the teacher's trajectory there."""
    truth = gt["positions"][pair["kind_index"], pair["goal_index"]]
    row = metrics(robot, traj, truth, gt["goals"][pair["goal_index"]], seconds)
    return {"kind": pair["kind"], "goal_index": pair["goal_index"], "demo": pair["demo"], "error": None, **row}


def run_baseline(fn, robot: Robot, gt: dict, todo: list[dict]) -> list[dict]:
    rows = []
    for p in todo:
        t0 = time.perf_counter()
        try:
            traj = fn(p["demo"], gt["goals"][p["goal_index"]])
        except RuntimeError as e:
            rows.append({"kind": p["kind"], "goal_index": p["goal_index"], "demo": p["demo"], "error": str(e)})
            continue
        rows.append(score(robot, gt, p, traj, time.perf_counter() - t0))
    return rows


def z_between(codes: list[dict], demo_goals: np.ndarray, demo: int, goal: np.ndarray) -> tuple[float, ...]:
    """The secondary protocol's z: the codes of the demonstrations on demo's discrete code, weighted by
    the inverse squared distance of their goals (demo_goals (N, 3) m) to the goal (3,) m."""
    c = codes[demo]["c"]
    same = [i for i, code in enumerate(codes) if code["c"] == c]
    w = inverse_square_weights(demo_goals[same], goal, MIN_GOAL_DISTANCE_M)
    z = np.array([codes[i]["z"] for i in same])
    return tuple(float(v) for v in w @ z)


def run_atp(loaded, demos: np.ndarray, robot: Robot, gt: dict, todo: list[dict],
            between: bool = False) -> tuple[list[dict], list[dict]]:
    """ATP at every pair (one batch) -> (rows, the demonstrations' codes [{"c", "z"}]). between: z by
    z_between (the codes of the kind's demonstrations interpolated by goal), not the nearest's own."""
    atp = AtpMethod(loaded, demos)
    codes = atp.codes
    demo_goals = robot.fk(demos[:, -1])

    def z_of(p):
        goal = gt["goals"][p["goal_index"]]
        return z_between(codes, demo_goals, p["demo"], goal) if between else tuple(codes[p["demo"]]["z"])
    requests = [PlanRequest(goal=tuple(gt["goals"][p["goal_index"]]), c=codes[p["demo"]]["c"], z=z_of(p))
                for p in todo]
    t0 = time.perf_counter()
    results = atp.planner.plan_batch(requests)
    per_plan = (time.perf_counter() - t0) / max(len(todo), 1)
    rows = []
    for p, out in zip(todo, results):
        if not hasattr(out, "positions"):
            rows.append({"kind": p["kind"], "goal_index": p["goal_index"], "demo": p["demo"],
                         "error": getattr(out, "message", str(out))})
            continue
        rows.append({**score(robot, gt, p, out.positions, per_plan), "raw_goal_error_m": out.raw_goal_error_m})
    return rows, [{"c": int(c["c"]), "z": [round(float(v), 3) for v in c["z"]]} for c in codes]


# --- summaries ---------------------------------------------------------------------------------------
def _stats(values) -> dict | None:
    """values (n,) -> their median, 90th percentile and largest (None when empty)."""
    v = np.asarray(values, dtype=np.float64)
    if not len(v):
        return None
    return {"median": float(np.median(v)), "p90": float(np.percentile(v, 90)), "max": float(v.max())}


def summarize(rows: list[dict], kinds: tuple[str, ...]) -> dict:
    """A method's rows -> its joint RMS (rad), per kind, goal error (m), end-effector path RMS (m)."""
    ok = [r for r in rows if r["error"] is None]
    out = {"pairs": len(rows), "failed": len(rows) - len(ok),
           "joint_rms_rad": _stats([r["joint_rms_rad"] for r in ok]),
           "joint_rms_rad_median_per_kind": {k: float(np.median([r["joint_rms_rad"] for r in ok if r["kind"] == k]))
                                             for k in kinds if any(r["kind"] == k for r in ok)},
           "goal_error_m": _stats([r["goal_error_m"] for r in ok]),
           "ee_rms_m": _stats([r["ee_rms_m"] for r in ok]),
           "within_limits": f"{sum(r['within_limits'] for r in ok)} of {len(ok)}"}
    if ok and "raw_goal_error_m" in ok[0]:
        out["raw_goal_error_m"] = _stats([r["raw_goal_error_m"] for r in ok])
    return out


def ratios(per_method: dict[str, list[dict]]) -> dict:
    """ATP's median joint RMS over each baseline's, over the pairs every method planned, with targets."""
    done = [{(r["kind"], r["goal_index"]) for r in rows if r["error"] is None} for rows in per_method.values()]
    common = set.intersection(*done)

    def median(name):
        return float(np.median([r["joint_rms_rad"] for r in per_method[name]
                                if (r["kind"], r["goal_index"]) in common]))
    atp = median("atp")
    out = {"over": f"the {len(common)} pairs every method planned"}
    for name, target in ATP_TARGET_RATIOS.items():
        ratio = atp / median(name)
        out[f"atp/{name}"] = {"ratio": ratio, "target": f"<= {target}", "met": bool(ratio <= target)}
    for name in set(per_method) - set(ATP_TARGET_RATIOS) - {"atp"}:
        out[f"atp/{name}"] = {"ratio": atp / median(name), "target": None, "met": None}
    return out


def grouping(codes: list[int], kind_of: np.ndarray, kinds: tuple[str, ...]) -> dict:
    """Whether the demonstrations' discrete codes (N,) partition them exactly by kind: every kind's
    demonstrations on one code, different kinds on different codes."""
    codes = np.asarray(codes)
    per_kind = {k: sorted(set(codes[kind_of == i].tolist())) for i, k in enumerate(kinds)}
    one_each = all(len(c) == 1 for c in per_kind.values())
    exact = one_each and len({c[0] for c in per_kind.values()}) == len(kinds)
    return {"codes_per_kind": per_kind, "exact": bool(exact), "distinct_codes": int(len(set(codes.tolist())))}


# --- training ----------------------------------------------------------------------------------------
def atp_train_command() -> list[str]:
    """The installed `atp-train` beside this interpreter (the venv's), else the module."""
    exe = Path(sys.executable).with_name("atp-train")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "atp.cli.train"]


def train(demos_path: Path, store: Path, seed: int, train_args: str, log=sys.stderr):
    """`atp-train DEMOS --store STORE --name family --seed SEED --quiet --no-pictures TRAIN_ARGS` ->
    (the loaded model, {"argv", "seconds", "output": atp-train's JSON summary})."""
    argv = [*atp_train_command(), str(demos_path), "--store", str(store), "--name", MODEL_NAME,
            "--seed", str(seed), "--quiet", "--no-pictures", *shlex.split(train_args)]
    print(f"training seed {seed}: {shlex.join(argv)}", file=log, flush=True)
    t0 = time.perf_counter()
    proc = subprocess.run(argv, capture_output=True, text=True)
    seconds = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"atp-train failed ({proc.returncode}): {proc.stderr.strip()[-2000:]}")
    try:
        output = json.loads(proc.stdout)
    except json.JSONDecodeError:
        output = {"stdout": proc.stdout[-2000:]}
    print(f"  {seconds:.0f} s", file=log, flush=True)
    return load_model(store, MODEL_NAME), {"argv": argv[1:], "seconds": round(seconds, 1), "output": output}


# --- the benchmark -----------------------------------------------------------------------------------
def seed_run(seed: int, demos_path: Path, store: Path, train_args: str, demos: np.ndarray, kind_of: np.ndarray,
             robot: Robot, gt: dict, todo: list[dict], base_rows: dict) -> tuple[dict, list[dict]]:
    """Train one seed and score it -> (its summary, its ATP rows)."""
    loaded, info = train(demos_path, store, seed, train_args)
    rows, codes = run_atp(loaded, demos, robot, gt, todo)
    between_rows, _ = run_atp(loaded, demos, robot, gt, todo, between=True)
    summary = summarize(rows, gt["kinds"])
    between = summarize(between_rows, gt["kinds"])
    group = grouping([c["c"] for c in codes], kind_of, gt["kinds"])
    out = {"seed": seed, "model": loaded.ident, "training_seconds": info["seconds"],
           "atp_train_output": {k: info["output"].get(k) for k in
                                ("demo_codes", "kinds_found", "informative_channels", "kl_per_channel",
                                 "raw_goal_error_m", "training_seconds")},
           "atp": summary, "ratios": ratios({"atp": rows, **base_rows}),
           "atp_z_between": {**between, "ratios": ratios({"atp": between_rows, **base_rows})},
           "grouping": {**group, "demo_codes": [c["c"] for c in codes], "demo_z": [c["z"] for c in codes],
                        "raw_goal_error_median_m": summary["raw_goal_error_m"]["median"]
                        if summary.get("raw_goal_error_m") else None}}
    print(f"  seed {seed}: atp median joint RMS {summary['joint_rms_rad']['median']:.4f} rad, codes "
          f"{group['codes_per_kind']}, exact {group['exact']}", file=sys.stderr, flush=True)
    return out, rows


def run(seeds, train_args: str) -> dict:
    robot = get_robot(family.ROBOT_NAME)
    kinds = family.kinds()
    t0 = time.perf_counter()
    gt = family.ground_truth(robot)
    with tempfile.TemporaryDirectory(prefix="atp-family-") as tmp:
        tmp = Path(tmp)
        demos_path = tmp / "family_demos.npz"
        dem = family.make_demos(demos_path, robot)
        teacher_s = time.perf_counter() - t0
        demos = dem.positions
        kind_of = np.array([kinds.index(label.rsplit("_", 1)[0]) for label in dem.labels])
        demo_goals = robot.fk(demos[:, -1])
        todo = pairs(gt, demo_goals, kind_of)
        base_rows = {name: run_baseline(fn, robot, gt, todo) for name, fn in baselines(robot, demos, kind_of).items()}
        for name, rows in base_rows.items():
            print(f"  {name}: median joint RMS {summarize(rows, kinds)['joint_rms_rad']['median']:.4f} rad",
                  file=sys.stderr, flush=True)
        runs, atp_rows = [], {}
        for seed in seeds:
            out, rows = seed_run(seed, demos_path, tmp / f"store_seed{seed}", train_args, demos, kind_of, robot, gt,
                                 todo, base_rows)
            runs.append(out)
            atp_rows[seed] = rows
    status = gt["status"]
    return {
        "train_args": train_args, "seeds": list(seeds), "kinds": list(kinds),
        "demonstrations": {"count": len(dem.labels), "labels": list(dem.labels),
                           "goals_m": {k: np.round(family.demo_goals(k), 4).tolist() for k in kinds},
                           "checks": family.check(robot, demos, demo_goals)},
        "heldout_goals": len(gt["goals"]), "heldout_goals_m": np.round(gt["goals"], 4).tolist(),
        "taught_per_kind": {k: int(np.sum(status[i] == family.STATUS_OK)) for i, k in enumerate(kinds)},
        "not_taught_per_kind": {k: {s: int(np.sum(status[i] == s)) for s in sorted(set(status[i]))
                                    if s != family.STATUS_OK} for i, k in enumerate(kinds)},
        "heldout_checks": family.check(robot, gt["positions"], gt["goals"][None]),
        "teacher_seconds": round(teacher_s, 1), "pairs": len(todo),
        "baselines": {name: summarize(rows, kinds) for name, rows in base_rows.items()},
        "runs": runs,
        "exact_grouping": f"{sum(r['grouping']['exact'] for r in runs)} of {len(runs)}",
        "targets": {f"atp/{k}": f"<= {v}" for k, v in ATP_TARGET_RATIOS.items()},
        "ratios_median_over_seeds": {k: float(np.median([r["ratios"][k]["ratio"] for r in runs]))
                                     for k in (f"atp/{b}" for b in ATP_TARGET_RATIOS)} if runs else None,
        "pair_rows": pair_table(todo, base_rows, atp_rows),
    }


def pair_table(todo: list[dict], base_rows: dict, atp_rows: dict) -> dict:
    """Per pair [kind, goal index, demo index] and per method its joint RMS (rad, 4 significant digits;
    None where it failed), in the pairs' order."""
    def column(rows):
        by = {(r["kind"], r["goal_index"]): r for r in rows}
        return [float(f"{by[(p['kind'], p['goal_index'])]['joint_rms_rad']:.4g}")
                if by[(p["kind"], p["goal_index"])]["error"] is None else None for p in todo]
    cols = {name: column(rows) for name, rows in base_rows.items()}
    cols.update({f"atp_seed{s}": column(rows) for s, rows in atp_rows.items()})
    return {"pairs": [[p["kind"], p["goal_index"], p["demo"]] for p in todo], "joint_rms_rad": cols}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--train-args", default=DEFAULT_TRAIN_ARGS,
                    help=f"atp-train's options, one string, passed through (default {DEFAULT_TRAIN_ARGS!r})")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0], help="one training per seed (atp-train --seed)")
    ap.add_argument("--out", type=Path, default=None, help="write the result here (JSON)")
    args = ap.parse_args(argv)
    result = run(args.seeds, args.train_args)
    emit(result, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Arms the project does not ship (issue 8, "Must show"): for pybullet_data's Franka Panda and xArm 6,
teach the four grasps of atp_sim.tasks from the arm's home, train with the README's flags
(`--motion-types 2 --restarts 2`, the paper's sizes), and report the demonstrations' codes, the
decoder's raw goal error over the model's own goal region, and plans over that region: projected goal
error checked with PyBullet's FK of the original URDF, and executions on the simulated arm.

    python -m bench.own_arms [--arms panda xarm6] [--epochs 250] [--goals 20] [--out bench/results/own_arms.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pybullet as p

from atp.cli.train import main as atp_train
from atp.learn.demos import Demonstrations, save_demonstrations
from atp.robot.kinematics import resolve_robot
from atp.plan.planner import Planner, PlanRequest
from atp.store import load_model
from atp_sim.config import SimConfig
from atp_sim.controller import Controller
from atp_sim.tasks import EXAMPLE_ARMS, grasp_demonstrations
from bench.common import emit

README_FLAGS = ["--motion-types", "2", "--restarts", "2"]


class BulletFK:
    """End-effector positions of the ORIGINAL URDF by PyBullet (independent of atp's kinematics)."""

    def __init__(self, urdf: Path, joint_names, ee_link: str):
        self.cid = p.connect(p.DIRECT)
        self.body = p.loadURDF(str(urdf), useFixedBase=True, physicsClientId=self.cid)
        idx = {}
        for j in range(p.getNumJoints(self.body, physicsClientId=self.cid)):
            info = p.getJointInfo(self.body, j, physicsClientId=self.cid)
            idx[info[1].decode()] = j
            if info[12].decode() == ee_link:
                self.ee = j
        self.joints = [idx[n] for n in joint_names]

    def __call__(self, q) -> np.ndarray:
        for j, v in zip(self.joints, q):
            p.resetJointState(self.body, j, float(v), physicsClientId=self.cid)
        return np.array(p.getLinkState(self.body, self.ee, computeForwardKinematics=True, physicsClientId=self.cid)[4])

    def close(self):
        p.disconnect(self.cid)


def run_arm(name: str, epochs: int, n_goals: int, workdir: Path) -> dict:
    spec = EXAMPLE_ARMS[name]
    urdf = spec.urdf_path()
    robot = resolve_robot(str(urdf), ee_link=spec.ee_link, home=spec.home)
    t0 = time.perf_counter()
    positions, labels, goal = grasp_demonstrations(robot, 50)
    teach_s = time.perf_counter() - t0
    demos_file = workdir / f"{name}.npz"
    save_demonstrations(demos_file, Demonstrations(robot.name, robot.joint_names, positions, labels))
    argv = [str(demos_file), "--robot", str(urdf), "--store", str(workdir / "store"), "--name", name, "--seed", "0",
            "--epochs", str(epochs), "--quiet", "--no-pictures", *README_FLAGS]
    if spec.ee_link:
        argv += ["--ee-link", spec.ee_link]
    if atp_train(argv) != 0:
        raise RuntimeError(f"atp-train failed for {name}")
    loaded = load_model(workdir / "store", name)
    report = json.loads((loaded.path / "report.json").read_text())
    planner = Planner(loaded)
    region = planner.region
    rng = np.random.default_rng(0)
    goals = region.points_m[rng.choice(len(region.points_m), n_goals, replace=False)]
    codes = sorted(set(report["demo_codes"]))
    fk = BulletFK(urdf, robot.joint_names, robot.ee_link)
    rows = []
    try:
        with Controller(SimConfig(model_store=str(workdir / "store"), model=name, realtime=False)) as sim:
            for i, g in enumerate(goals):
                c = codes[i % len(codes)]
                res = planner.plan_batch([PlanRequest(goal=tuple(g), c=c)])[0]
                if not hasattr(res, "positions"):
                    rows.append({"goal": g.tolist(), "c": c, "error": f"{res.code}: {res.message}"})
                    continue
                bullet_err = float(np.linalg.norm(fk(res.positions[-1]) - g))
                sim.reset(None)
                rep = sim.execute({"joint_names": list(robot.joint_names), "positions": res.positions.tolist(),
                                   "velocities": res.velocities.tolist(),
                                   "time_from_start": res.time_from_start.tolist()})
                rows.append({"goal": np.round(g, 4).tolist(), "c": c, "raw_goal_error_m": res.raw_goal_error_m,
                             "planned_goal_error_m": res.goal_error_m, "pybullet_goal_error_m": bullet_err,
                             "executed_status": rep["status"], "executed_goal_error_m": rep["final_goal_error_m"]})
    finally:
        fk.close()
    ok = [r for r in rows if "error" not in r]
    return {
        "arm": name, "urdf": spec.urdf, "ee_link": robot.ee_link, "dof": robot.dof, "demo_labels": list(labels),
        "demo_codes": report["demo_codes"], "demo_z": report["demo_z"],
        "informative_channels": report["informative_channels"], "kl_per_channel": report["kl_per_channel"],
        "goal_region_box_m": loaded.manifest["goal_region"]["box_m"],
        "raw_goal_error_over_region_m": {k: report["raw_goal_error_m"][k] for k in ("median", "max", "over")},
        "decoded_max_step_rad": report["decoded_max_step_rad"], "training_seconds": report["training_seconds"],
        "restarts": report["restarts"], "teach_seconds": round(teach_s, 1),
        "plans": {"goals": len(rows), "refused": len(rows) - len(ok),
                  "pybullet_goal_error_max_m": max(r["pybullet_goal_error_m"] for r in ok),
                  "planned_goal_error_max_m": max(r["planned_goal_error_m"] for r in ok),
                  "executed_completed": sum(r["executed_status"] == "completed" for r in ok),
                  "executed_goal_error_median_m": float(np.median([r["executed_goal_error_m"] for r in ok])),
                  "executed_goal_error_max_m": max(r["executed_goal_error_m"] for r in ok)},
        "runs": rows,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--arms", nargs="+", default=sorted(EXAMPLE_ARMS), choices=sorted(EXAMPLE_ARMS))
    ap.add_argument("--epochs", type=int, default=250)
    ap.add_argument("--goals", type=int, default=20, help="plans over each model's goal region")
    ap.add_argument("--out", type=Path)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="atp-own-arms-") as tmp:
        results = []
        for name in args.arms:
            r = run_arm(name, args.epochs, args.goals, Path(tmp))
            print(json.dumps({k: v for k, v in r.items() if k != "runs"}), file=sys.stderr, flush=True)
            results.append(r)
    emit({"flags": README_FLAGS, "epochs": args.epochs, "arms": results}, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Makes the paper's four demonstrations on the simulated arm, in the paper's order:
two grasps of a bottle from different approach angles, two grasps of a bag with different hand
orientations, all from the home posture to x_g = [0, -0.7, 0.2] in T = 50 waypoints.

    python model_store/demos/make_paper_demos.py [--robot lwr4] [--out model_store/demos/paper_grasps_lwr4.npz]

Teaching as a person does with a pendant: a bottle is grasped from the side, the hand pointing
along the approach direction, coming in the last 15 cm straight along it; the two bottle demos
approach straight ahead, one horizontally and one descending at 30 degrees. (Approach angles to the
left and right were tried first: they swing the wrist through its singularity, j5 and j7 flipping
half a turn in one waypoint, which no teacher would do.) A bag is grasped from above,
the hand pointing down, coming down the last 20 cm; the two bag demos turn the hand 45 degrees
either way about the vertical from the home posture's orientation.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from atp.constants import NUM_WAYPOINTS, PAPER_GOAL_M
from atp.learn.demos import Demonstrations, save_demonstrations
from atp.robot.kinematics import Robot, get_robot
from atp_sim.teach import KeyPose, drive, frame_from_axes, teach_by_key_poses
from atp_sim.world import world

BOTTLE_APPROACH_ELEVATION_DEG = (0.0, 30.0)    # downward from horizontal
BOTTLE_APPROACH_LENGTH_M = 0.15
BAG_HAND_YAW_DEG = (-45.0, 45.0)        # relative to the home posture's hand yaw
BAG_APPROACH_HEIGHT_M = 0.20
TRANSFER_S, APPROACH_S = 2.0, 1.0


def bottle_keys(goal: np.ndarray, angle_deg: float) -> list[KeyPose]:
    e = np.radians(angle_deg)
    d = np.array([0.0, -np.cos(e), -np.sin(e)])      # approach direction, away from the robot and down
    rot = frame_from_axes(d, [0.0, 0.0, 1.0])
    return [KeyPose(goal - BOTTLE_APPROACH_LENGTH_M * d, rot, TRANSFER_S), KeyPose(goal, rot, APPROACH_S)]


def bag_keys(goal: np.ndarray, home_rot: np.ndarray, yaw_deg: float) -> list[KeyPose]:
    home_x = home_rot[:, 0] * np.array([1.0, 1.0, 0.0])
    y = np.radians(yaw_deg)
    c, s = np.cos(y), np.sin(y)
    x = np.array([c * home_x[0] - s * home_x[1], s * home_x[0] + c * home_x[1], 0.0])
    rot = frame_from_axes([0.0, 0.0, -1.0], x)
    above = goal + np.array([0.0, 0.0, BAG_APPROACH_HEIGHT_M])
    return [KeyPose(above, rot, TRANSFER_S), KeyPose(goal, rot, APPROACH_S)]


def style_keys(robot: Robot, goal, bag_yaw_deg=BAG_HAND_YAW_DEG,
               bottle_elevation_deg=BOTTLE_APPROACH_ELEVATION_DEG) -> list[tuple[str, list[KeyPose]]]:
    """The four styles' key poses for a goal (3,) m, in the paper's order: [(label, keys), ...].
    At PAPER_GOAL_M these are the stored demonstrations; at other goals, what the teacher would show
    there (bench/generalization.py uses them as ground truth)."""
    goal = np.asarray(goal, dtype=np.float64)
    home_rot = robot.fk_pose(robot.home)[:3, :3]
    plans = [(f"bottle_down_{a:.0f}deg", bottle_keys(goal, a)) for a in bottle_elevation_deg]
    plans += [(f"bag_yaw_{y:+.0f}deg", bag_keys(goal, home_rot, y)) for y in bag_yaw_deg]
    return plans


def main(robot_name: str, out: Path, bag_yaw_deg=BAG_HAND_YAW_DEG, bottle_elevation_deg=BOTTLE_APPROACH_ELEVATION_DEG) -> dict:
    robot = get_robot(robot_name)
    goal = np.array(PAPER_GOAL_M)
    plans = style_keys(robot, goal, bag_yaw_deg, bottle_elevation_deg)
    trajs, report = [], {}
    with world(robot) as w:
        for label, keys in plans:
            traj, times = teach_by_key_poses(robot, keys, NUM_WAYPOINTS)
            tracking = drive(w, traj, times)
            report[label] = {"goal_error_m": float(np.linalg.norm(robot.fk(traj[-1]) - goal)), **tracking}
            trajs.append(traj)
    demos = Demonstrations(robot=robot.name, joint_names=robot.joint_names, positions=np.stack(trajs),
                           labels=tuple(l for l, _ in plans))
    save_demonstrations(out, demos)
    out.with_suffix(".report.json").write_text(json.dumps(report, indent=2))
    return report


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--robot", default="lwr4")
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--bag-yaw-deg", type=float, nargs=2, default=BAG_HAND_YAW_DEG)
    ap.add_argument("--bottle-elevation-deg", type=float, nargs=2, default=BOTTLE_APPROACH_ELEVATION_DEG)
    args = ap.parse_args()
    out = args.out or Path(__file__).with_name(f"paper_grasps_{args.robot}.npz")
    print(json.dumps(main(args.robot, out, tuple(args.bag_yaw_deg), tuple(args.bottle_elevation_deg)), indent=2))

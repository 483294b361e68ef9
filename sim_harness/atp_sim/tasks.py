"""A teaching script for any arm: the paper's family of grasps (two side grasps at different approach
elevations, two top grasps with the hand turned either way), placed relative to the arm's own home
posture instead of the paper's fixed goal. Tests and benchmarks use it to make demonstrations of arms
the project does not ship; it is what a person with a teach pendant would do on a new arm.

Positions in the robot's base frame, metres; rotations (3, 3).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from atp.robot.kinematics import Robot
from atp_sim.teach import KeyPose, frame_from_axes, teach_by_key_poses

SIDE_ELEVATION_DEG = (30.0, 60.0)       # approach direction, downward from horizontal
TOP_YAW_DEG = (-45.0, 45.0)             # hand turned about the vertical from the home orientation
SIDE_APPROACH_M = 0.12
TOP_APPROACH_M = 0.15
TRANSFER_S, APPROACH_S = 2.0, 1.0
DENSE_IK_ITERATIONS = 30


@dataclass(frozen=True)
class GraspTask:
    """goal_offset_m (3,): the goal relative to the hand's home position, in the base frame, with its
    horizontal part taken along the direction from the base to the hand (so 'forward' is away from the
    robot whatever way it faces)."""

    forward_m: float = 0.15
    down_m: float = 0.25
    side_elevation_deg: tuple[float, float] = SIDE_ELEVATION_DEG
    top_yaw_deg: tuple[float, float] = TOP_YAW_DEG


def _tilt(rot: np.ndarray, z_axis: np.ndarray) -> np.ndarray:
    """`rot` (3, 3) turned by the smallest rotation that takes its z axis onto z_axis (3,): the hand
    tilted, as a teacher would, rather than re-gripped."""
    from scipy.spatial.transform import Rotation

    a, b = rot[:, 2], np.asarray(z_axis, float) / np.linalg.norm(z_axis)
    axis = np.cross(a, b)
    s, c = np.linalg.norm(axis), float(a @ b)
    if s < 1e-9:
        return rot.copy()
    return Rotation.from_rotvec(axis / s * np.arctan2(s, c)).as_matrix() @ rot


def task_goal(robot: Robot, task: GraspTask = GraspTask()) -> np.ndarray:
    """The task's goal (3,) m: forward of and below the hand at home."""
    home = robot.fk(robot.home)
    radial = home * np.array([1.0, 1.0, 0.0])
    radial = radial / np.linalg.norm(radial) if np.linalg.norm(radial) > 1e-6 else np.array([1.0, 0.0, 0.0])
    return home + task.forward_m * radial + np.array([0.0, 0.0, -task.down_m])


def grasp_key_poses(robot: Robot, goal: np.ndarray, task: GraspTask = GraspTask()) -> list[tuple[str, list[KeyPose]]]:
    """The four demonstrations' key poses: (label, keys) for side grasps at each elevation (the hand's
    z axis along the approach, horizontal part radial) and top grasps at each yaw (hand pointing down)."""
    goal = np.asarray(goal, dtype=np.float64)
    radial = goal * np.array([1.0, 1.0, 0.0])
    radial /= np.linalg.norm(radial)
    home_x = robot.fk_pose(robot.home)[:3, 0] * np.array([1.0, 1.0, 0.0])
    if np.linalg.norm(home_x) < 1e-6:
        home_x = np.cross([0.0, 0.0, 1.0], radial)
    home_x /= np.linalg.norm(home_x)
    out = []
    home_rot = robot.fk_pose(robot.home)[:3, :3]
    for e in task.side_elevation_deg:
        er = np.radians(e)
        d = np.cos(er) * radial + np.array([0.0, 0.0, -np.sin(er)])
        rot = _tilt(home_rot, d)
        out.append((f"side_down_{e:.0f}deg", [KeyPose(goal - SIDE_APPROACH_M * d, rot, TRANSFER_S),
                                              KeyPose(goal, rot, APPROACH_S)]))
    for y in task.top_yaw_deg:
        yr = np.radians(y)
        c, s = np.cos(yr), np.sin(yr)
        x = np.array([c * home_x[0] - s * home_x[1], s * home_x[0] + c * home_x[1], 0.0])
        rot = frame_from_axes([0.0, 0.0, -1.0], x)
        out.append((f"top_yaw_{y:+.0f}deg", [KeyPose(goal + np.array([0.0, 0.0, TOP_APPROACH_M]), rot, TRANSFER_S),
                                             KeyPose(goal, rot, APPROACH_S)]))
    return out


def grasp_demonstrations(robot: Robot, num_waypoints: int, task: GraspTask = GraspTask(),
                         goal: np.ndarray | None = None) -> tuple[np.ndarray, tuple[str, ...], np.ndarray]:
    """Teach the four grasps from the robot's home -> (positions (4, T, D) rad, labels, goal (3,) m)."""
    goal = task_goal(robot, task) if goal is None else np.asarray(goal, dtype=np.float64)
    trajs, labels = [], []
    for label, keys in grasp_key_poses(robot, goal, task):
        traj, _ = teach_by_key_poses(robot, keys, num_waypoints, dense_iterations=DENSE_IK_ITERATIONS)
        trajs.append(traj)
        labels.append(label)
    return np.stack(trajs), tuple(labels), goal


@dataclass(frozen=True)
class ExampleArm:
    """An arm the project does not ship, from pybullet_data: urdf relative to pybullet_data's folder,
    ee_link (None: the URDF's one obvious tip), home (D,) rad a teacher would start from."""

    urdf: str
    ee_link: str | None
    home: tuple[float, ...]

    def urdf_path(self):
        from pathlib import Path

        import pybullet_data

        return Path(pybullet_data.getDataPath()) / self.urdf


# Test and benchmark material: a 7-joint arm with fingers off its chain (the Panda, tip the hand) and a
# 6-joint arm with a `world` root link and package:// meshes (the xArm 6, tip found by itself).
EXAMPLE_ARMS = {
    "panda": ExampleArm("franka_panda/panda.urdf", "panda_hand", (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785)),
    "xarm6": ExampleArm("xarm/xarm6_robot.urdf", None, (0.0, -0.3, -0.9, 0.0, 1.2, 0.0)),
}

"""Teaching demonstrations as a person would with a teach pendant: Cartesian key poses, joined by
minimum-jerk motions, solved through IK along the way, and driven on the simulated arm.

The demonstration stored is the commanded joint trajectory sampled at T waypoints; the simulated
arm's tracking of it is reported alongside (it is what a position-controlled arm executes).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from atp.ik import solve_ik
from atp.kinematics import Robot

DENSE_STEPS_PER_SECOND = 200      # IK solves per second of motion (keeps consecutive solves close)
DEMO_GOAL_TOL_M = 1e-6


@dataclass(frozen=True)
class KeyPose:
    """A Cartesian key pose reached `duration_s` after the previous one. position (3,) m, rotation (3, 3)."""

    position: np.ndarray
    rotation: np.ndarray
    duration_s: float


def minimum_jerk(s: np.ndarray) -> np.ndarray:
    """Minimum-jerk phase 10s^3 - 15s^4 + 6s^5 for s in [0, 1]."""
    return s**3 * (10 - 15 * s + 6 * s**2)


def cartesian_path(start: KeyPose, keys: list[KeyPose]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Dense path through the key poses -> (times (N,), positions (N, 3), rotations (N, 3, 3))."""
    times, positions, rotations = [0.0], [start.position], [start.rotation]
    t0, prev = 0.0, start
    for key in keys:
        n = max(2, int(round(key.duration_s * DENSE_STEPS_PER_SECOND)))
        s = np.linspace(0, 1, n + 1)[1:]
        phase = minimum_jerk(s)
        slerp = Slerp([0, 1], Rotation.from_matrix(np.stack([prev.rotation, key.rotation])))
        times.extend(t0 + s * key.duration_s)
        positions.extend(prev.position + phase[:, None] * (key.position - prev.position))
        rotations.extend(slerp(phase).as_matrix())
        t0 += key.duration_s
        prev = key
    return np.array(times), np.array(positions), np.array(rotations)


def teach_by_key_poses(robot: Robot, keys: list[KeyPose], num_waypoints: int) -> tuple[np.ndarray, np.ndarray]:
    """Joint trajectory (T, D) and its times (T,) s that start at the robot's home and pass the keys."""
    home_pose = robot.fk_pose(robot.home)
    start = KeyPose(home_pose[:3, 3], home_pose[:3, :3], 0.0)
    times, positions, rotations = cartesian_path(start, keys)
    q = robot.home.copy()
    dense = [q]
    for pos, rot in zip(positions[1:], rotations[1:]):
        q, _ = solve_ik(robot, pos, rot, q, q_rest=robot.home)
        dense.append(q)
    dense = np.array(dense)
    sample_t = np.linspace(0, times[-1], num_waypoints)
    traj = np.stack([np.interp(sample_t, times, dense[:, d]) for d in range(robot.dof)], axis=1)
    # The last sample is the last IK solve; refine it so the demonstration ends on the goal.
    traj[-1], err = solve_ik(robot, keys[-1].position, keys[-1].rotation, traj[-1], q_rest=robot.home)
    traj[0] = robot.home
    if err > DEMO_GOAL_TOL_M:
        raise RuntimeError(f"demonstration does not reach its final key pose: {err:.2e} m")
    return traj, sample_t


def drive(world, trajectory: np.ndarray, times: np.ndarray) -> dict:
    """Drive the simulated arm along trajectory (T, D) at times (T,), as the teacher would watch it.

    Returns tracking figures: RMS and max joint error (rad) and final end-effector position (3,) m.
    """
    from atp_sim.world import SIM_TIMESTEP_S

    world.reset(trajectory[0])
    sim_t = np.arange(0, times[-1] + 1.0, SIM_TIMESTEP_S)
    ref = np.stack([np.interp(sim_t, times, trajectory[:, d]) for d in range(trajectory.shape[1])], 1)
    vel = np.gradient(ref, SIM_TIMESTEP_S, axis=0)
    errs = []
    for q_ref, qd_ref in zip(ref, vel):
        world.command(q_ref, qd_ref)
        world.step()
        errs.append(world.joint_state()[0] - q_ref)
    errs = np.array(errs)
    return {
        "tracking_rms_rad": float(np.sqrt(np.mean(errs**2))),
        "tracking_max_rad": float(np.abs(errs).max()),
        "final_ee_position_m": world.ee_pose()[0].tolist(),
    }

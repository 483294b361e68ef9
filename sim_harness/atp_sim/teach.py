"""Teaching demonstrations as a person would with a teach pendant: Cartesian key poses, joined by
minimum-jerk motions, solved through IK along the way, and driven on the simulated arm.

The demonstration stored is the commanded joint trajectory sampled at T waypoints; the simulated
arm's tracking of it is reported alongside (it is what a position-controlled arm executes).
`record` instead stores what the arm did: it drives the arm (along key poses, or replaying joint
states) and samples the measured joints, as kinesthetic teaching records a real arm.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from atp.errors import InvalidArgumentError
from atp.robot.ik import solve_ik
from atp.robot.kinematics import Robot

DENSE_STEPS_PER_SECOND = 200      # IK solves per second of motion (keeps consecutive solves close)
DEMO_GOAL_TOL_M = 1e-6


@dataclass(frozen=True)
class KeyPose:
    """A Cartesian key pose reached `duration_s` after the previous one. position (3,) m, rotation (3, 3)."""

    position: np.ndarray
    rotation: np.ndarray
    duration_s: float


def frame_from_axes(z_axis, x_axis) -> np.ndarray:
    """Rotation (3, 3) whose z axis is z_axis (3,) and whose x axis is x_axis (3,) made orthogonal to it."""
    z = np.asarray(z_axis, float) / np.linalg.norm(z_axis)
    x = np.asarray(x_axis, float)
    x = x - z * (x @ z)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z], axis=1)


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


def teach_by_key_poses(robot: Robot, keys: list[KeyPose], num_waypoints: int,
                       dense_iterations: int = 300) -> tuple[np.ndarray, np.ndarray]:
    """Joint trajectory (T, D) and its times (T,) s that start at the robot's home and pass the keys.

    dense_iterations caps each IK solve along the dense path (the final pose is always solved fully):
    a solve seeded from its neighbour meets the pose in a few iterations and then spends the rest
    pulling towards home in the null space, which later solves continue anyway. 300 is what the
    paper's stored demonstrations were made with; ~30 is ten times faster and reaches the same keys."""
    home_pose = robot.fk_pose(robot.home)
    start = KeyPose(home_pose[:3, 3], home_pose[:3, :3], 0.0)
    times, positions, rotations = cartesian_path(start, keys)
    q = robot.home.copy()
    dense = [q]
    for pos, rot in zip(positions[1:], rotations[1:]):
        q, _ = solve_ik(robot, pos, rot, q, q_rest=robot.home, max_iterations=dense_iterations)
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


# --- recording demonstrations on the simulated arm -----------------------------------------------
RECORD_SETTLE_S = 0.25      # hold the last commanded posture this long before the final sample


def record(world, positions: np.ndarray, times: np.ndarray, num_waypoints: int,
           settle_s: float = RECORD_SETTLE_S) -> tuple[np.ndarray, dict]:
    """Drive the arm through joint positions (N, D) at times (N,) s from positions[0] and record what it
    does: the measured joints resampled to num_waypoints equally spaced instants (T, D) rad, the last
    one taken after settling on the final posture. Returns (recording (T, D), tracking figures)."""
    from atp_sim.world import SIM_TIMESTEP_S

    positions = np.asarray(positions, dtype=np.float64)
    times = np.asarray(times, dtype=np.float64)
    if positions.ndim != 2 or times.shape != (positions.shape[0],) or positions.shape[0] < 2:
        raise InvalidArgumentError(f"positions (N, D) and times (N,) expected, got {positions.shape} and "
                                   f"{times.shape}", field="positions")
    if np.any(np.diff(times) <= 0):
        raise InvalidArgumentError("times must be strictly increasing", field="time_from_start")
    times = times - times[0]
    world.reset(positions[0])
    sim_t = np.arange(0.0, times[-1] + 0.5 * SIM_TIMESTEP_S, SIM_TIMESTEP_S)
    ref = np.stack([np.interp(sim_t, times, positions[:, d]) for d in range(positions.shape[1])], 1)
    vel = np.gradient(ref, SIM_TIMESTEP_S, axis=0)
    measured = [world.joint_state()[0]]
    # PyBullet's position motor lands at q_target + dt * qd_target: command each sample with its
    # velocity, arrive at the next one.
    for q_ref, qd_ref in zip(ref[:-1], vel[:-1]):
        world.track(q_ref, qd_ref)
        world.step()
        measured.append(world.joint_state()[0])
    zeros = np.zeros(positions.shape[1])
    for _ in range(int(round(settle_s / SIM_TIMESTEP_S))):
        world.track(positions[-1], zeros)
        world.step()
    measured = np.array(measured)
    sample_t = np.linspace(0.0, sim_t[-1], num_waypoints)
    rec = np.stack([np.interp(sample_t, sim_t, measured[:, d]) for d in range(measured.shape[1])], 1)
    rec[-1] = world.joint_state()[0]
    err = measured - ref
    return rec, {"tracking_rms_rad": float(np.sqrt(np.mean(err**2))), "tracking_max_rad": float(np.abs(err).max()),
                 "final_ee_position_m": world.ee_pose()[0].tolist()}


def record_key_poses(world, robot: Robot, keys: list[KeyPose], num_waypoints: int,
                     dense_iterations: int = 300) -> tuple[np.ndarray, dict]:
    """Teach by Cartesian key poses (IK along a minimum-jerk path from home) and record the arm driving
    it -> (recording (T, D) rad, tracking figures). dense_iterations: as teach_by_key_poses."""
    traj, times = teach_by_key_poses(robot, keys, max(num_waypoints, _dense_waypoints(keys)), dense_iterations)
    return record(world, traj, times, num_waypoints)


def _dense_waypoints(keys: list[KeyPose]) -> int:
    """Waypoints of the commanded path: DENSE_STEPS_PER_SECOND over the keys' total duration."""
    return int(sum(k.duration_s for k in keys) * DENSE_STEPS_PER_SECOND) + 1


def key_poses_from_doc(doc: list, start_rotation: np.ndarray) -> list[KeyPose]:
    """Key poses from JSON: [{"position": [3] m, "rotation": [[3] x 3] | "rpy_deg": [3] (extrinsic xyz),
    "duration_s": s}, ...]; a key without an orientation keeps the previous one's."""
    if not isinstance(doc, list) or not doc:
        raise InvalidArgumentError("keys must be a non-empty list of key poses", field="keys")
    rot = np.asarray(start_rotation, dtype=np.float64)
    keys = []
    for i, k in enumerate(doc):
        try:
            pos = np.asarray(k["position"], dtype=np.float64)
            duration = float(k["duration_s"])
            if "rotation" in k:
                rot = np.asarray(k["rotation"], dtype=np.float64)
            elif "rpy_deg" in k:
                rot = Rotation.from_euler("xyz", k["rpy_deg"], degrees=True).as_matrix()
        except (KeyError, TypeError, ValueError) as e:
            raise InvalidArgumentError(f"key {i}: needs position [3] m and duration_s, optionally rotation "
                                       f"[[3] x 3] or rpy_deg [3] ({e})", field=f"keys[{i}]") from None
        if pos.shape != (3,) or rot.shape != (3, 3) or not duration > 0:
            raise InvalidArgumentError(f"key {i}: position must be 3 numbers, rotation 3x3, duration_s > 0",
                                       field=f"keys[{i}]")
        keys.append(KeyPose(pos, rot, duration))
    return keys

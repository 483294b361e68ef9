"""The ROS 2 arm's execution report, in the simulator's fields (docs/sim.md, `atp_client.sim.ExecutionReport`),
from the joint states measured during the motion. Pure: arrays in, a dict out.

Shapes: sample_times (N,) s since the trajectory was sent; sample_positions (N, D) rad, the robot's
joint order; final_q (D,) rad.
"""

from __future__ import annotations

import numpy as np

from atp.robot.kinematics import Robot
from atp_sim.config import EXECUTION_GOAL_TOLERANCE_M, REPORT_SAMPLE_HZ
from atp_sim.trajectory import Reference, Trajectory


def tracking_errors(ref: Reference, sample_times: np.ndarray, sample_positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per joint (D,) RMS and max of measured minus reference over the samples within the trajectory's
    duration (zeros without samples there)."""
    inside = (sample_times >= 0) & (sample_times <= ref.duration_s)
    dof = ref.end.shape[0]
    if not inside.any():
        return np.zeros(dof), np.zeros(dof)
    q_ref, _ = ref(sample_times[inside])
    err = sample_positions[inside] - q_ref
    return np.sqrt(np.mean(err**2, axis=0)), np.max(np.abs(err), axis=0)


def downsample(sample_times: np.ndarray, sample_positions: np.ndarray, rate_hz: float = REPORT_SAMPLE_HZ):
    """The samples at most one per 1/rate_hz, the last one always kept -> (times list, positions list)."""
    keep, next_t = [], -np.inf
    for i, t in enumerate(sample_times):
        if t >= next_t - 1e-9:
            keep.append(i)
            next_t = t + 1.0 / rate_hz
    if len(sample_times) and keep[-1] != len(sample_times) - 1:
        keep.append(len(sample_times) - 1)
    return sample_times[keep].tolist(), sample_positions[keep].tolist()


def execution_report(robot: Robot, arm: str, traj: Trajectory, ref: Reference, goal_m: np.ndarray, goal_source: str,
                     start_offset: np.ndarray, sample_times: np.ndarray, sample_positions: np.ndarray,
                     final_q: np.ndarray, status: str, elapsed_s: float, extra: dict | None = None) -> dict:
    """status: completed | cancelled | timeout | aborted | rejected. elapsed_s: wall time from sending the
    trajectory to this report."""
    rms, mx = tracking_errors(ref, sample_times, sample_positions)
    ee = robot.fk(final_q)
    goal_err = float(np.linalg.norm(ee - goal_m))
    times, positions = downsample(sample_times, sample_positions)
    report = {
        "robot": arm,
        "joint_names": list(robot.joint_names),
        "status": status,
        "cancelled": status == "cancelled",
        "success": status == "completed" and goal_err <= EXECUTION_GOAL_TOLERANCE_M,
        "goal_tolerance_m": EXECUTION_GOAL_TOLERANCE_M,
        "tracking_rms_rad": rms.tolist(),
        "tracking_max_rad": mx.tolist(),
        "final_positions": np.asarray(final_q, dtype=np.float64).tolist(),
        "final_ee_position_m": np.asarray(ee).tolist(),
        "goal_m": np.asarray(goal_m, dtype=np.float64).tolist(),
        "goal_source": goal_source,
        "final_goal_error_m": goal_err,
        "final_waypoint_error_m": float(np.linalg.norm(ee - robot.fk(traj.positions[-1]))),
        "start_offset_rad": float(np.abs(start_offset).max()),
        "duration_s": ref.duration_s,
        "executed_s": elapsed_s,
        "settle_s": max(0.0, elapsed_s - ref.duration_s),
        "wall_s": elapsed_s,
        "sim_seconds_per_wall_second": None,     # a real arm: its time is the wall clock's
        "realtime": True,
        "executed": {"time_from_start": times, "positions": positions},
        "contacts": [],                          # not measured on a real arm
        "scene_bodies": [],
        "excluded": [],
    }
    report.update(extra or {})
    return report

"""Trajectories the simulated arm accepts: parsing the wire payload, the safety checks made before any
motion, and the smooth reference the position controller follows.

Pure functions of the payload, the robot and the arm's current joints; no PyBullet, no Zenoh.
Shapes: times (T,) s; positions (T, D) rad; velocities (T, D) rad/s; goal (3,) m.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import msgpack
import numpy as np
from scipy.interpolate import CubicHermiteSpline, CubicSpline

from atp.errors import InvalidArgumentError
from atp.robot.kinematics import Robot
from atp.robot.orientation import HandOrientation
from atp_sim.config import (JOINT_LIMIT_SLACK_RAD, LIMIT_CHECK_SAMPLES_PER_S, MAX_TRAJECTORY_DURATION_S,
                            MAX_WAYPOINTS, VELOCITY_LIMIT_SLACK)


@dataclass(frozen=True)
class Trajectory:
    """A validated trajectory in the robot's joint order. velocities None: a clamped cubic spline
    (zero velocity at both ends) is fitted through the positions. goal None: FK of the last waypoint."""

    times: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray | None
    goal: np.ndarray | None
    orientation: HandOrientation | None = None       # the plan's goal_orientation (its target), if it carries one
    start_time_unix_s: float | None = None           # when its first point applies (a replacement), unix time

    @property
    def duration_s(self) -> float:
        return float(self.times[-1] - self.times[0])


def decode_payload(payload: bytes) -> dict:
    """JSON, or msgpack when the bytes are not a JSON object."""
    if not payload:
        raise InvalidArgumentError("empty payload: expected a trajectory (JSON or msgpack)", field="payload")
    if payload.lstrip()[:1] == b"{":
        try:
            doc = json.loads(payload)
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise InvalidArgumentError(f"payload is not valid JSON: {e}", field="payload") from None
    else:
        try:
            doc = msgpack.unpackb(payload, raw=False)
        except (msgpack.UnpackException, ValueError) as e:
            raise InvalidArgumentError(f"payload is neither a JSON object nor msgpack: {e}", field="payload") from None
    if not isinstance(doc, dict):
        raise InvalidArgumentError("payload must be an object", field="payload")
    return doc


def _array(doc: dict, key: str, ndim: int) -> np.ndarray:
    try:
        arr = np.asarray(doc[key], dtype=np.float64)
    except (TypeError, ValueError):
        raise InvalidArgumentError(f"{key} must be numbers", field=key) from None
    if arr.ndim != ndim:
        want = "(T,)" if ndim == 1 else "(T, D)"
        raise InvalidArgumentError(f"{key}: expected shape {want}, got {arr.shape}", field=key)
    if not np.all(np.isfinite(arr)):
        raise InvalidArgumentError(f"{key} has non-finite values", field=key)
    return arr


def parse_trajectory(doc: dict, robot: Robot) -> Trajectory:
    """A plan reply (`joint_names`, `positions`, `velocities`, `time_from_start`, maybe `goal`) or bare
    `positions` with `time_from_start`, reordered to the robot's joints. Shape and value checks only."""
    for key in ("positions", "time_from_start"):
        if key not in doc:
            raise InvalidArgumentError(f"missing '{key}'", field=key)
    positions = _array(doc, "positions", 2)
    times = _array(doc, "time_from_start", 1)
    t_count = positions.shape[0]
    if not 2 <= t_count <= MAX_WAYPOINTS:
        raise InvalidArgumentError(f"positions: expected 2..{MAX_WAYPOINTS} waypoints, got {t_count}",
                                   field="positions")
    if times.shape != (t_count,):
        raise InvalidArgumentError(f"time_from_start: expected shape ({t_count},), got {times.shape}",
                                   field="time_from_start")
    if np.any(np.diff(times) <= 0):
        raise InvalidArgumentError("time_from_start must be strictly increasing", field="time_from_start")
    if times[0] < 0 or times[-1] - times[0] > MAX_TRAJECTORY_DURATION_S:
        raise InvalidArgumentError(f"time_from_start must start at >= 0 s and last at most "
                                   f"{MAX_TRAJECTORY_DURATION_S} s", field="time_from_start")
    names = doc.get("joint_names")
    if names is None:
        order = np.arange(robot.dof)
    else:
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
            raise InvalidArgumentError("joint_names must be a list of strings", field="joint_names")
        if sorted(names) != sorted(robot.joint_names) or len(set(names)) != len(names):
            raise InvalidArgumentError(f"joint_names {names} do not match {robot.name}'s joints "
                                       f"{list(robot.joint_names)}", field="joint_names")
        order = np.array([names.index(n) for n in robot.joint_names])
    if positions.shape[1] != robot.dof:
        raise InvalidArgumentError(f"positions: expected {robot.dof} joints per waypoint for {robot.name}, got "
                                   f"{positions.shape[1]}", field="positions")
    velocities = None
    if doc.get("velocities") is not None:
        velocities = _array(doc, "velocities", 2)
        if velocities.shape != positions.shape:
            raise InvalidArgumentError(f"velocities: expected shape {positions.shape}, got {velocities.shape}",
                                       field="velocities")
        velocities = velocities[:, order]
    goal = None
    if doc.get("goal") is not None:
        goal = _array(doc, "goal", 1)
        if goal.shape != (3,):
            raise InvalidArgumentError(f"goal: expected 3 numbers (m), got shape {goal.shape}", field="goal")
    orientation = None
    if doc.get("goal_orientation") is not None:
        orientation = HandOrientation.from_dict(doc["goal_orientation"])
    start = doc.get("start_time_unix_s")
    if start is not None and (isinstance(start, bool) or not isinstance(start, (int, float)) or not np.isfinite(start)):
        raise InvalidArgumentError("start_time_unix_s must be a finite number (unix time, s)", field="start_time_unix_s")
    return Trajectory(times=times - times[0], positions=positions[:, order], velocities=velocities, goal=goal,
                      orientation=orientation, start_time_unix_s=None if start is None else float(start))


def minimum_jerk(s: np.ndarray) -> np.ndarray:
    """10s^3 - 15s^4 + 6s^5 on [0, 1], clipped outside."""
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10 - 15 * s + 6 * s**2)


def minimum_jerk_rate(s: np.ndarray) -> np.ndarray:
    """d/ds of minimum_jerk, zero outside [0, 1]."""
    inside = (s >= 0) & (s <= 1)
    return np.where(inside, 30 * s**2 * (1 - s) ** 2, 0.0)


class Reference:
    """The motion the controller follows: a cubic through the waypoints (Hermite on the given velocities,
    or a clamped spline), plus a start offset (the arm's joints minus the first waypoint, within the
    start tolerance) that fades out by minimum jerk over the whole duration, so the motion begins
    exactly where the arm is and ends exactly on the last waypoint."""

    def __init__(self, traj: Trajectory, start_offset: np.ndarray | None = None):
        if traj.velocities is not None:
            self.spline = CubicHermiteSpline(traj.times, traj.positions, traj.velocities, axis=0)
        else:
            self.spline = CubicSpline(traj.times, traj.positions, axis=0, bc_type="clamped")
        self.rate = self.spline.derivative()
        self.duration_s = traj.duration_s
        self.end = traj.positions[-1]
        dof = traj.positions.shape[1]
        self.offset = np.zeros(dof) if start_offset is None else np.asarray(start_offset, dtype=np.float64)

    def __call__(self, t) -> tuple[np.ndarray, np.ndarray]:
        """t scalar or (N,) s -> (q (D,) or (N, D) rad, qd rad/s); held at the end after the duration."""
        t = np.clip(np.asarray(t, dtype=np.float64), 0.0, self.duration_s)
        s = t / self.duration_s
        fade = 1.0 - minimum_jerk(s)
        q = self.spline(t) + np.multiply.outer(fade, self.offset)
        qd = self.rate(t) - np.multiply.outer(minimum_jerk_rate(s) / self.duration_s, self.offset)
        return q, qd

    def dense(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(times (N,), q (N, D), qd (N, D)) sampled at LIMIT_CHECK_SAMPLES_PER_S, waypoints' span."""
        n = max(2, int(np.ceil(self.duration_s * LIMIT_CHECK_SAMPLES_PER_S)) + 1)
        t = np.linspace(0.0, self.duration_s, n)
        q, qd = self(t)
        return t, q, qd


def check_limits(robot: Robot, traj: Trajectory, ref: Reference) -> None:
    """Refuse waypoints or interpolated motion beyond the joint or velocity limits (InvalidArgumentError)."""
    names = robot.joint_names
    out = (traj.positions < robot.lower - JOINT_LIMIT_SLACK_RAD) | (traj.positions > robot.upper + JOINT_LIMIT_SLACK_RAD)
    if out.any():
        t, j = np.argwhere(out)[0]
        raise InvalidArgumentError(
            f"waypoint {t}: {names[j]} = {traj.positions[t, j]:.4f} rad is outside its limits "
            f"[{robot.lower[j]:.4f}, {robot.upper[j]:.4f}]", field="positions")
    vmax = robot.velocity_limits * (1.0 + VELOCITY_LIMIT_SLACK)
    if traj.velocities is not None:
        fast = np.abs(traj.velocities) > vmax
        if fast.any():
            t, j = np.argwhere(fast)[0]
            raise InvalidArgumentError(
                f"waypoint {t}: {names[j]} velocity {traj.velocities[t, j]:.3f} rad/s exceeds its limit "
                f"{robot.velocity_limits[j]:.3f} rad/s", field="velocities")
    times, q, qd = ref.dense()
    out = (q < robot.lower - JOINT_LIMIT_SLACK_RAD) | (q > robot.upper + JOINT_LIMIT_SLACK_RAD)
    if out.any():
        i, j = np.argwhere(out)[0]
        raise InvalidArgumentError(
            f"t = {times[i]:.3f} s: the interpolated {names[j]} = {q[i, j]:.4f} rad leaves its limits "
            f"[{robot.lower[j]:.4f}, {robot.upper[j]:.4f}]", field="positions")
    ratio = np.abs(qd) / robot.velocity_limits
    i, j = np.unravel_index(np.argmax(ratio), ratio.shape)
    if ratio[i, j] > 1.0 + VELOCITY_LIMIT_SLACK:
        raise InvalidArgumentError(
            f"t = {times[i]:.3f} s: {names[j]} would move at {qd[i, j]:.3f} rad/s, {ratio[i, j]:.2f}x its limit "
            f"{robot.velocity_limits[j]:.3f} rad/s (slow the trajectory down)", field="time_from_start")


def check_takeover(robot: Robot, q_new: np.ndarray, qd_new: np.ndarray, q_ref: np.ndarray, qd_ref: np.ndarray,
                   tolerance_rad: float, velocity_tolerance: float, late_s: float = 0.0) -> np.ndarray:
    """A replacement's state where it takes over (q_new, qd_new (D,): its first point, or its reference late_s
    into it when it arrived late_s after its start time) against the replaced reference there (q_ref, qd_ref)
    -> the offset q_ref - q_new (D,); InvalidArgumentError (field positions or velocities) when a joint is
    farther than tolerance_rad, or its velocity farther than velocity_tolerance rad/s."""
    late = (f" (it arrived {late_s * 1e3:.0f} ms after its start time: send it earlier, or plan from the "
            f"reference further ahead)") if late_s > 0 else ""
    offset = np.asarray(q_ref, dtype=np.float64) - np.asarray(q_new, dtype=np.float64)
    j = int(np.argmax(np.abs(offset)))
    if abs(offset[j]) > tolerance_rad:
        raise InvalidArgumentError(
            f"the trajectory starts {abs(offset[j]):.4f} rad from the reference of the motion it would replace, "
            f"at {robot.joint_names[j]} (tolerance {tolerance_rad} rad): plan from the arm's reference state at "
            f"the takeover instant (state?at=<unix s>){late}", field="positions")
    dv = np.asarray(qd_ref, dtype=np.float64) - np.asarray(qd_new, dtype=np.float64)
    j = int(np.argmax(np.abs(dv)))
    if abs(dv[j]) > velocity_tolerance:
        raise InvalidArgumentError(
            f"the trajectory's first velocity differs by {abs(dv[j]):.4f} rad/s from the reference of the motion "
            f"it would replace, at {robot.joint_names[j]} (tolerance {velocity_tolerance} rad/s): plan with the "
            f"reference's velocity as constraints.start_velocity{late}", field="velocities")
    return offset


def check_start(robot: Robot, traj: Trajectory, q_now: np.ndarray, tolerance_rad: float) -> np.ndarray:
    """The start offset q_now - positions[0] (D,) rad; InvalidArgumentError if any joint is farther than
    tolerance_rad from the arm."""
    offset = np.asarray(q_now, dtype=np.float64) - traj.positions[0]
    j = int(np.argmax(np.abs(offset)))
    if abs(offset[j]) > tolerance_rad:
        raise InvalidArgumentError(
            f"the trajectory starts {abs(offset[j]):.4f} rad away from the arm at {robot.joint_names[j]} "
            f"(tolerance {tolerance_rad} rad): plan with the arm's current joints as the start constraint, "
            f"or reset the arm", field="start")
    return offset

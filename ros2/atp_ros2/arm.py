"""The ROS 2 arm: its joint states in, checked trajectories out to a ros2_control
joint_trajectory_controller (a JointTrajectory on /<controller>/joint_trajectory, or a
FollowJointTrajectory goal), execution reports back. No zenoh here beyond the node's entities.

Threads: joint states arrive on zenoh's thread (`_on_joint_state`); execute, state and stop are called
from query threads. An execute blocks its own thread until the motion's end (arrival, the action's
result, stop, or the timeout); state and stop answer meanwhile.
"""

from __future__ import annotations

import collections
import logging
import threading
import time
import uuid
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from atp.errors import AtpError, InvalidArgumentError
from atp.robot.kinematics import Robot
from atp_ros2 import cdr
from atp_ros2.config import (CANCEL_TIMEOUT_S, MAX_CLOCK_OFFSET_S, RATE_WINDOW, SEND_GOAL_TIMEOUT_S,
                             STATE_PUBLISH_MAX_HZ, BridgeConfig)
from atp_ros2.interfaces import CANCEL_GOAL, FOLLOW_JOINT_TRAJECTORY, JOINT_STATE, JOINT_TRAJECTORY
from atp_ros2.node import Ros2Node, ServiceCallError
from atp_ros2.report import execution_report
from atp_sim.trajectory import Reference, Trajectory, check_limits, check_start, parse_trajectory

log = logging.getLogger("atp_ros2")

# action_msgs/msg/GoalStatus
GOAL_STATUS = {0: "unknown", 1: "accepted", 2: "executing", 3: "canceling", 4: "succeeded", 5: "canceled",
               6: "aborted"}
REPORT_STATUS = {4: "completed", 5: "cancelled", 6: "aborted"}
ZERO_TIME = {"sec": 0, "nanosec": 0}


class ArmStateError(AtpError):
    """No usable joint state: none received, too old, or without the chain's joints."""

    code = "internal"

    def __init__(self, message: str):
        super().__init__(message, field="state")


class GoalRejectedError(AtpError):
    code = "internal"

    def __init__(self, message: str):
        super().__init__(message, field="controller")


def chain_state(msg: dict, joint_names: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray | None] | None:
    """A JointState message's positions (D,) rad and velocities (D,) rad/s (None when it has none) in the
    chain's order, matched by name. None when the message names none of the chain's joints (another
    publisher's); ValueError naming what is wrong when it names some but not all, or is malformed."""
    names, pos, vel = msg["name"], msg["position"], msg["velocity"]
    if len(pos) != len(names):
        raise ValueError(f"{len(names)} names but {len(pos)} positions")
    index = {n: i for i, n in enumerate(names)}
    missing = [n for n in joint_names if n not in index]
    if len(missing) == len(joint_names):
        return None
    if missing:
        raise ValueError(f"the joint state lacks the chain's joints {missing} (it names {list(names)})")
    q = np.array([pos[index[n]] for n in joint_names], dtype=np.float64)
    qd = np.array([vel[index[n]] for n in joint_names], dtype=np.float64) if len(vel) == len(names) else None
    if not np.all(np.isfinite(q)):
        raise ValueError("non-finite joint positions")
    return q, qd


def trajectory_message(joint_names, traj: Trajectory | None) -> dict:
    """A trajectory_msgs/JointTrajectory of a checked trajectory (None: the empty one, which stops the
    controller). Stamp zero: the controller starts it on receipt."""
    points = []
    if traj is not None:
        for i in range(traj.positions.shape[0]):
            points.append({"positions": traj.positions[i].tolist(),
                           "velocities": traj.velocities[i].tolist() if traj.velocities is not None else [],
                           "time_from_start": cdr.duration(float(traj.times[i]))})
    return {"header": {"stamp": ZERO_TIME, "frame_id": ""}, "joint_names": list(joint_names), "points": points}


@dataclass
class _Snapshot:
    q: np.ndarray
    qd: np.ndarray | None
    stamp_s: float
    received: float              # time.monotonic()


@dataclass
class _Motion:
    traj: Trajectory
    ref: Reference
    goal_m: np.ndarray
    goal_source: str
    start_offset: np.ndarray
    t0: float = 0.0              # time.monotonic() when the trajectory was sent
    t0_unix: float = 0.0         # time.time() then
    times: list = field(default_factory=list)
    positions: list = field(default_factory=list)
    done: threading.Event = field(default_factory=threading.Event)
    status: str | None = None
    extra: dict = field(default_factory=dict)
    goal_id: bytes | None = None
    lock: threading.Lock = field(default_factory=threading.Lock)

    def finish(self, status: str, **extra) -> None:
        with self.lock:
            if self.status is None:
                self.status = status
                self.extra.update(extra)
                self.done.set()

    def wait(self, timeout_s: float) -> str:
        if not self.done.wait(max(0.0, timeout_s)):
            self.finish("timeout")
        return self.status  # type: ignore[return-value]


class Ros2Arm:
    """The arm behind one ros2_control controller. close() undeclares its ROS 2 entities."""

    def __init__(self, cfg: BridgeConfig, robot: Robot, node: Ros2Node,
                 on_state: Callable[[dict], None] | None = None):
        self.cfg, self.robot, self.node, self.on_state = cfg, robot, node, on_state
        self._lock = threading.Lock()
        self._latest: _Snapshot | None = None
        self._problem: str | None = None
        self._arrivals: collections.deque = collections.deque(maxlen=RATE_WINDOW)
        self._motion: _Motion | None = None
        self._last_put = 0.0
        if cfg.interface == "topic":
            self._publisher = node.publisher(cfg.topic(), JOINT_TRAJECTORY)
        else:
            base = cfg.action() + "/_action/"
            self._send_goal = node.client(base + "send_goal", FOLLOW_JOINT_TRAJECTORY + "_SendGoal")
            self._get_result = node.client(base + "get_result", FOLLOW_JOINT_TRAJECTORY + "_GetResult")
            self._cancel = node.client(base + "cancel_goal", CANCEL_GOAL)
        self.command_key = self._publisher.key if cfg.interface == "topic" else self._send_goal.key
        self.joint_states_topic = node.resolve(cfg.joint_states, "joint_states")
        node.subscription(cfg.joint_states, JOINT_STATE, self._on_joint_state)

    # --- joint states ---------------------------------------------------------------------------
    def _on_joint_state(self, msg: dict, _attachment) -> None:
        now = time.monotonic()
        try:
            got = chain_state(msg, self.robot.joint_names)
        except ValueError as e:
            with self._lock:
                self._problem = f"{self.joint_states_topic}: {e}"
            return
        if got is None:
            return
        q, qd = got
        stamp = cdr.seconds(msg["header"]["stamp"])
        snap = _Snapshot(q, qd, stamp, now)
        with self._lock:
            self._latest = snap
            self._problem = None
            self._arrivals.append(now)
            motion = self._motion
        if motion is not None:
            # The message's stamp says when the arm was there; its arrival is later by the broadcaster's
            # period and the transport. Stamps far from this clock (another machine unsynchronised, a
            # simulated clock) fall back to the arrival time.
            t = (stamp - motion.t0_unix if stamp > 0 and abs(stamp - time.time()) < MAX_CLOCK_OFFSET_S
                 else now - motion.t0)
            with motion.lock:
                motion.times.append(t)
                motion.positions.append(q)
            if (self.cfg.interface == "topic" and t >= motion.ref.duration_s
                    and np.max(np.abs(q - motion.ref.end)) <= self.cfg.arrival_tolerance_rad):
                motion.finish("completed")
        if self.on_state is not None and now - self._last_put >= 1.0 / STATE_PUBLISH_MAX_HZ:
            self._last_put = now
            self.on_state(self._state_doc(snap))

    def _fresh(self) -> _Snapshot:
        with self._lock:
            snap, problem = self._latest, self._problem
        if snap is None:
            raise ArmStateError(f"no joint state with {self.robot.name}'s joints {list(self.robot.joint_names)} has "
                                f"arrived on {self.joint_states_topic}" + (f" ({problem})" if problem else ""))
        age = time.monotonic() - snap.received
        if age > self.cfg.stale_after_s:
            raise ArmStateError(f"the newest joint state on {self.joint_states_topic} is {age:.2f} s old (stale after "
                                f"{self.cfg.stale_after_s} s)" + (f"; since then: {problem}" if problem else ""))
        return snap

    def _rate_hz(self) -> float:
        with self._lock:
            a = list(self._arrivals)
        return (len(a) - 1) / (a[-1] - a[0]) if len(a) > 1 and a[-1] > a[0] else 0.0

    def _state_doc(self, snap: _Snapshot) -> dict:
        pose = self.robot.fk_pose(snap.q)
        return {"robot": self.cfg.name, "sim_time_s": snap.stamp_s,
                "joint_names": list(self.robot.joint_names), "positions": snap.q.tolist(),
                "velocities": (snap.qd if snap.qd is not None else np.zeros_like(snap.q)).tolist(),
                "velocities_measured": snap.qd is not None,
                "ee_position_m": pose[:3, 3].tolist(), "ee_rotation": pose[:3, :3].tolist(),
                "moving": self._motion is not None, "state_rate_hz": self._rate_hz(),
                "age_s": time.monotonic() - snap.received, "source": "ros2", "topic": self.joint_states_topic}

    def state(self) -> dict:
        """The newest joint state as the simulator's state message (`sim_time_s`: the message's stamp, s)."""
        return self._state_doc(self._fresh())

    # --- execute / stop -------------------------------------------------------------------------
    def execute(self, doc: dict) -> dict:
        """Check a trajectory as the simulator does, send it, wait for its end -> the execution report.
        Refusals raise InvalidArgumentError (nothing is sent); no usable joint state ArmStateError."""
        traj = parse_trajectory(doc, self.robot)
        goal, source = ((traj.goal, "plan") if traj.goal is not None
                        else (self.robot.fk(traj.positions[-1]), "last_waypoint"))
        self._refuse_if_busy()                # as the simulator: before the start is compared with the arm
        offset = check_start(self.robot, traj, self._fresh().q, self.cfg.start_tolerance_rad)
        ref = Reference(traj)                 # what the controller follows: through the waypoints as given
        check_limits(self.robot, traj, ref)
        motion = _Motion(traj, ref, np.asarray(goal, dtype=np.float64), source, offset)
        with self._lock:
            self._refuse_if_busy()
            motion.t0, motion.t0_unix = time.monotonic(), time.time()
            self._motion = motion
        try:
            self._send(motion)
            status = motion.wait(ref.duration_s + self.cfg.timeout_margin_s)
        finally:
            with self._lock:
                self._motion = None
        return self._report(motion, status)

    def _refuse_if_busy(self) -> None:
        if self._motion is not None:
            raise InvalidArgumentError("the arm is executing another trajectory: stop it first", field="state")

    def _send(self, motion: _Motion) -> None:
        msg = trajectory_message(self.robot.joint_names, motion.traj)
        if self.cfg.interface == "topic":
            self._publisher.put(msg)
            motion.t0, motion.t0_unix = time.monotonic(), time.time()     # the controller starts on receipt
            return
        motion.goal_id = uuid.uuid4().bytes
        reply = self._send_goal.call({"goal_id": {"uuid": motion.goal_id}, "goal": {"trajectory": msg}},
                                     SEND_GOAL_TIMEOUT_S)
        if not reply["accepted"]:
            raise GoalRejectedError(f"{self._send_goal.fq_name}: the controller rejected the goal")
        motion.t0, motion.t0_unix = time.monotonic(), time.time()         # an accepted goal starts executing
        threading.Thread(target=self._await_result, args=(motion,), daemon=True).start()

    def _await_result(self, motion: _Motion) -> None:
        timeout = motion.ref.duration_s + self.cfg.timeout_margin_s
        try:
            res = self._get_result.call({"goal_id": {"uuid": motion.goal_id}}, timeout)
        except ServiceCallError as e:           # the waiter's own timeout reports it
            log.warning("no result for goal %s: %s", motion.goal_id.hex(), e.message)
            return
        status = int(res["status"])
        motion.finish(REPORT_STATUS.get(status, GOAL_STATUS.get(status, "unknown")),
                      action_status=GOAL_STATUS.get(status, str(status)),
                      error_code=int(res["result"]["error_code"]), error_string=res["result"]["error_string"])

    def stop(self) -> dict:
        """Halt the arm: an empty trajectory (topic), or cancel every goal (action) ->
        {"stopped": an atp motion was running, "positions": [D] the newest measured, or null}."""
        with self._lock:
            motion, snap = self._motion, self._latest
        if self.cfg.interface == "topic":
            self._publisher.put(trajectory_message(self.robot.joint_names, None))
        else:
            # A zero goal id and a zero stamp cancel every goal of the action server (action_msgs/CancelGoal).
            self._cancel.call({"goal_info": {"goal_id": {"uuid": bytes(16)}, "stamp": ZERO_TIME}}, CANCEL_TIMEOUT_S)
        if motion is not None:
            motion.finish("cancelled")
        return {"stopped": motion is not None, "positions": snap.q.tolist() if snap is not None else None}

    def _report(self, motion: _Motion, status: str) -> dict:
        elapsed = time.monotonic() - motion.t0
        with motion.lock:
            times = np.array(motion.times, dtype=np.float64)
            positions = (np.array(motion.positions, dtype=np.float64) if motion.positions
                         else np.zeros((0, self.robot.dof)))
            extra = dict(motion.extra)
        with self._lock:
            snap = self._latest
        final_q = positions[-1] if len(positions) else (snap.q if snap is not None else motion.traj.positions[0])
        extra.update(interface=self.cfg.interface, controller=self.cfg.controller,
                     joint_states=self.joint_states_topic, samples=int(len(times)))
        if motion.goal_id is not None:
            extra["goal_id"] = motion.goal_id.hex()
        return execution_report(self.robot, self.cfg.name, motion.traj, motion.ref, motion.goal_m, motion.goal_source,
                                motion.start_offset, times, positions, final_q, status, elapsed, extra)

"""The simulated position-controlled arm: a physics thread that owns the PyBullet world and steps it,
following a trajectory when one is running and holding position otherwise; callers on other threads
submit, stop and reset through thread-safe methods. No Zenoh here (see node.py).

Timing: the physics steps at SIM_TIMESTEP_S. Idle time always follows the wall clock; a motion runs
in real time (`realtime=True`) or as fast as the CPU allows. The state callback fires at
`state_rate_hz` of simulated time, from the physics thread.
"""

from __future__ import annotations

import logging
import re
import threading
import time
from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np
import pybullet

from atp.errors import AtpError, InvalidArgumentError
from atp.robot.kinematics import ROBOT_NAMES, Robot, resolve_robot, with_home
from atp_sim.config import (EXECUTION_GOAL_TOLERANCE_M, NAME_PATTERN, REALTIME_LAG_RESET_S,
                            REPLACE_VELOCITY_TOLERANCE_RAD_S, REPORT_SAMPLE_HZ, SimConfig)
from atp_sim.trajectory import Reference, Trajectory, check_limits, check_start, check_takeover, parse_trajectory
from atp_sim.world import PAPER_OBJECTS, SIM_TIMESTEP_S, World

log = logging.getLogger("atp_sim")

MAX_CONTACTS_REPORTED = 200     # contact episodes listed in one execution report
COMMAND_TIMEOUT_S = 5.0          # a stop or reset is answered within this (it takes one physics step)
STARTUP_TIMEOUT_S = 30.0


class SimInternalError(AtpError):
    code = "internal"


@dataclass
class Motion:
    """One execution in progress. Errors accumulate per joint (D,) over the trajectory phase."""

    traj: Trajectory
    ref: Reference
    goal_m: np.ndarray
    goal_source: str
    start_offset_rad: np.ndarray
    done: threading.Event = field(default_factory=threading.Event)
    report: dict | None = None
    error: AtpError | None = None
    q_grid: np.ndarray | None = None      # (N + 1, D) the reference at every physics step, rad
    qd_grid: np.ndarray | None = None     # (N + 1, D) rad/s
    steps: int = 0
    t: float = 0.0
    sq_sum: np.ndarray | None = None
    abs_max: np.ndarray | None = None
    count: int = 0
    sample_times: list = field(default_factory=list)
    sample_positions: list = field(default_factory=list)
    next_sample_t: float = 0.0
    wall_start: float = 0.0
    sim_start: float = 0.0
    # contact episodes between the arm and scene bodies: (body, link) -> [start s, end s, deepest m], open
    # while the contact lasts; closed ones move to `contact_log`
    open_contacts: dict = field(default_factory=dict)
    contact_log: list = field(default_factory=list)
    motion_id: int = 0                    # set when the arm takes it (every trajectory taken gets a new one)
    unix_start: float | None = None       # the unix time of its step 0 (step k is at unix_start + k dt)
    origin_shift: float = 0.0             # its trajectory's time at step 0 (a replacement's: its start time's
                                          # fraction of a step before the takeover step), s
    # the trajectory that takes over from this one at its step k (its own timeline): (k, Motion)
    replacement: tuple[int, "Motion"] | None = None

    def reference(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """The reference at this motion's step k: (q (D,), qd (D,)); held at the end after it."""
        if k < len(self.q_grid):
            return self.q_grid[k], self.qd_grid[k]
        return self.ref.end, np.zeros_like(self.ref.end)

    def remaining_steps(self, k: int) -> int:
        return max(0, len(self.q_grid) - 1 - k)

    @property
    def origin_unix(self) -> float | None:
        """The unix time of its trajectory's time 0 (None until its clock is known)."""
        return None if self.unix_start is None else self.unix_start - self.origin_shift

    def reference_at_unix(self, unix_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Its reference at unix time unix_s, in continuous time (the grid's step 0 before its clock is known)."""
        origin = self.origin_unix
        if origin is None:
            return self.reference(0)
        q, qd = self.ref(unix_s - origin)
        return np.asarray(q), np.asarray(qd)


def sim_robot(cfg: SimConfig) -> Robot:
    """The arm a simulator runs: a stored model's robot, or the one named by cfg.robot (built-in name
    or URDF path), under cfg.name when given. Raises AtpError subclasses naming what is wrong."""
    if cfg.model_store is not None:
        from atp.store import model_robot     # torch, for the store's weights format: only when asked

        robot = model_robot(cfg.model_store, cfg.model)
        if cfg.home is not None:
            robot = with_home(robot, cfg.home)
        if cfg.name:
            robot = replace(robot, name=cfg.name)
    else:
        robot = resolve_robot(cfg.robot, ee_link=cfg.ee_link, name=cfg.name, home=cfg.home)
    if not re.fullmatch(NAME_PATTERN, robot.name):
        raise InvalidArgumentError(f"the robot's name '{robot.name}' cannot be a key chunk; give --name",
                                   field="name")
    return robot


def shows_objects(cfg: SimConfig, robot: Robot) -> bool:
    """The paper's table, bottle and bag stand in the scene of its arms only, unless asked otherwise."""
    return cfg.with_objects if cfg.with_objects is not None else robot.name in ROBOT_NAMES


class Controller:
    """Owns the physics thread. Use as a context manager, or start() / close()."""

    def __init__(self, cfg: SimConfig, on_state: Callable[[dict], None] | None = None):
        self.cfg = cfg
        self.robot: Robot = sim_robot(cfg)
        self.on_state = on_state
        self._lock = threading.Lock()
        self._pending: Motion | None = None
        self._motion: Motion | None = None
        self._commands: list[tuple[str, object, threading.Event, dict]] = []
        self._shutdown = threading.Event()
        self._ready = threading.Event()
        self._failure: BaseException | None = None
        self._q = self.robot.home.copy()
        self._qd = np.zeros(self.robot.dof)
        self._motion_id = 0                          # of the last trajectory the arm took
        self._state: dict = {}
        # What the scene holds (atp.plan.obstacles.Obstacle), for pictures: the paper's objects until set_scene.
        self.scene_obstacles: tuple = PAPER_OBJECTS if shows_objects(cfg, self.robot) else ()
        self._scene_names = [o.name for o in self.scene_obstacles]
        self._excluded: list[str] = []
        self._thread = threading.Thread(target=self._run, name="atp-sim-physics", daemon=True)

    # --- lifecycle --------------------------------------------------------------------------------
    def start(self) -> "Controller":
        self._thread.start()
        if not self._ready.wait(STARTUP_TIMEOUT_S) or self._failure is not None:
            raise SimInternalError(f"the physics thread did not start: {self._failure}")
        return self

    def close(self) -> None:
        self._shutdown.set()
        if self._thread.is_alive():
            self._thread.join(timeout=COMMAND_TIMEOUT_S)

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.close()

    # --- API for other threads --------------------------------------------------------------------
    @property
    def moving(self) -> bool:
        with self._lock:
            return self._motion is not None or self._pending is not None

    def state(self) -> dict:
        """The latest published state (see _snapshot)."""
        with self._lock:
            return dict(self._state)

    def submit(self, doc: dict) -> Motion:
        """Check a trajectory payload and queue it; raises an AtpError (and nothing moves) if refused. During a
        motion it replaces that motion (ros2_control's joint_trajectory_controller semantics): at its
        start_time_unix_s (realtime only; absent or past, at once), starting from the reference state of that
        instant (check_takeover); the replaced motion's report says `replaced`."""
        self._check_alive()
        traj = parse_trajectory(doc, self.robot)
        if traj.goal is not None:
            goal, source = traj.goal, "plan"
        else:
            goal, source = self.robot.fk(traj.positions[-1]), "last_waypoint"
        with self._lock:
            running = self._motion or self._pending
            shift, unix_start = 0.0, None
            if running is None:
                offset = check_start(self.robot, traj, self._q, self.cfg.start_tolerance_rad)
                if traj.start_time_unix_s is not None and self.cfg.realtime and traj.start_time_unix_s > time.time():
                    unix_start = traj.start_time_unix_s            # at rest: held until its start time
            else:
                owner, k = self._takeover_point(running, traj.start_time_unix_s)
                takeover_unix = None if owner.unix_start is None else owner.unix_start + k * SIM_TIMESTEP_S
                at = traj.start_time_unix_s
                q_new = traj.positions[0]
                qd_new = traj.velocities[0] if traj.velocities is not None else np.zeros(self.robot.dof)
                late, unix_start = 0.0, takeover_unix
                if at is not None and takeover_unix is not None and at > takeover_unix - 1.5 * SIM_TIMESTEP_S:
                    # on time: its first point is the reference at its start time, in continuous time, and its
                    # clock keeps that origin (the takeover step comes up to one step after it)
                    q_ref, qd_ref = owner.reference_at_unix(at)
                    shift = max(0.0, takeover_unix - at)
                elif at is not None and takeover_unix is not None:
                    # late (joint_trajectory_controller's semantics): it is sampled where it would be by now, if
                    # that is where the replaced reference is at the takeover step
                    q_ref, qd_ref = owner.reference(k)
                    shift = late = takeover_unix - at
                    q_new, qd_new = Reference(traj)(min(shift, traj.duration_s))
                else:
                    q_ref, qd_ref = owner.reference(k)                  # at once: the takeover step's
                offset = check_takeover(self.robot, q_new, qd_new, q_ref, qd_ref, self.cfg.start_tolerance_rad,
                                        REPLACE_VELOCITY_TOLERANCE_RAD_S, late_s=late)
            ref = Reference(traj, offset)
            check_limits(self.robot, traj, ref)
            # The reference is evaluated once for every physics step, so the loop only indexes it.
            n = max(0, int(round((ref.duration_s - shift) / SIM_TIMESTEP_S)))
            q_grid, qd_grid = ref(shift + SIM_TIMESTEP_S * np.arange(0, n + 1))
            motion = Motion(traj=traj, ref=ref, goal_m=np.asarray(goal, dtype=np.float64), goal_source=source,
                            start_offset_rad=offset, q_grid=q_grid, qd_grid=qd_grid, origin_shift=shift,
                            unix_start=unix_start)
            if running is None:
                self._pending = motion
            else:
                dropped, owner.replacement = owner.replacement, (k, motion)
        if running is not None and dropped is not None:
            self._drop_chain(dropped[1], "replaced")        # scheduled later than this one: never taken
        return motion

    def _takeover_point(self, running: Motion, start_time_unix_s: float | None) -> tuple[Motion, int]:
        """Where a replacement starting at start_time_unix_s takes over: the motion of the chain that will be
        running then, and the step of its own timeline (at least the next physics step). Under the lock."""
        return self._chain_at(running, self._step_of(running, start_time_unix_s, at_least=1))

    def _step_of(self, running: Motion, unix_s: float | None, at_least: int) -> int:
        """The running motion's step (its own timeline) at unix time unix_s: the first step at or after it
        (step k is at unix_start + k dt; realtime only), at least at_least steps from now."""
        k = running.steps + at_least
        if unix_s is not None and self.cfg.realtime and running.unix_start is not None:
            k = max(k, int(np.ceil((unix_s - running.unix_start) / SIM_TIMESTEP_S - 1e-6)))
        return k

    @staticmethod
    def _chain_at(running: Motion, k: int) -> tuple[Motion, int]:
        """The motion of the chain running..replacements at the running motion's step k, and its own step."""
        m = running
        while m.replacement is not None and k >= m.replacement[0]:
            k -= m.replacement[0]
            m = m.replacement[1]
        return m, k

    def _drop_chain(self, motion: Motion, status: str) -> None:
        """End a motion that was never taken (and the ones scheduled after it): its waiter gets a report
        with `status`, nothing having moved."""
        with self._lock:
            q = self._q.copy()
        ee = self.robot.fk(q)
        while motion is not None:
            dof = self.robot.dof
            motion.report = {
                "robot": self.robot.name, "joint_names": list(self.robot.joint_names), "status": status,
                "cancelled": status == "cancelled", "success": False, "never_started": True, "motion_id": None,
                "goal_tolerance_m": EXECUTION_GOAL_TOLERANCE_M, "tracking_rms_rad": [0.0] * dof,
                "tracking_max_rad": [0.0] * dof, "final_positions": q.tolist(), "final_ee_position_m": ee.tolist(),
                "goal_m": motion.goal_m.tolist(), "goal_source": motion.goal_source,
                "final_goal_error_m": float(np.linalg.norm(ee - motion.goal_m)), "final_orientation_error_rad": None,
                "final_waypoint_error_m": float(np.linalg.norm(ee - self.robot.fk(motion.traj.positions[-1]))),
                "start_offset_rad": float(np.abs(motion.start_offset_rad).max()), "duration_s": motion.ref.duration_s,
                "executed_s": 0.0, "settle_s": 0.0, "wall_s": 0.0, "sim_seconds_per_wall_second": None,
                "realtime": self.cfg.realtime, "executed": {"time_from_start": [], "positions": []}, "contacts": [],
                "scene_bodies": [], "excluded": []}
            motion.done.set()
            nxt, motion.replacement = motion.replacement, None
            motion = nxt[1] if nxt is not None else None

    def reference_at(self, unix_s: float | None = None) -> dict:
        """The arm's reference state at unix time unix_s (default now; realtime only: in fast mode, now), in
        continuous time: what a trajectory that takes over then (start_time_unix_s = unix_s) starts from ->
        {positions, velocities (D,), motion_id, moving, remaining_s (until the reference rests, replacements
        included), at_unix_s}."""
        now = time.time()
        at = now if unix_s is None or not self.cfg.realtime else max(unix_s, now)
        with self._lock:
            running = self._motion or self._pending
            if running is None:
                q = self._state.get("positions", self._q.tolist())
                return {"positions": list(q), "velocities": [0.0] * self.robot.dof, "motion_id": self._motion_id,
                        "moving": False, "remaining_s": 0.0, "at_unix_s": at}
            m = running
            while m.replacement is not None and m.unix_start is not None:
                k, nxt = m.replacement
                origin = nxt.origin_unix                    # its start time: the reference switches then
                if at < (m.unix_start + k * SIM_TIMESTEP_S if origin is None else origin):
                    break
                m = nxt
            q, qd = m.reference_at_unix(at) if running.unix_start is not None else running.reference(running.steps)
            last = m
            while last.replacement is not None:
                last = last.replacement[1]
            end = None if last.origin_unix is None else last.origin_unix + last.ref.duration_s
            return {"positions": q.tolist(), "velocities": qd.tolist(), "motion_id": running.motion_id, "moving": True,
                    "remaining_s": max(0.0, end - at) if end is not None else running.ref.duration_s, "at_unix_s": at}

    def wait(self, motion: Motion, timeout: float | None = None) -> dict:
        """Block until the motion ends -> its execution report; raises its AtpError if it failed."""
        if not motion.done.wait(timeout):
            raise SimInternalError(f"the execution did not finish within {timeout} s")
        if motion.error is not None:
            raise motion.error
        return motion.report  # type: ignore[return-value]

    def execute(self, doc: dict, timeout: float | None = None) -> dict:
        return self.wait(self.submit(doc), timeout)

    def stop(self) -> dict:
        """Halt a running motion at once (hold where the arm is) -> {"stopped": bool, "positions": (D,)}."""
        return self._command("stop", None)

    def set_scene(self, obstacles, exclude=()) -> dict:
        """Replace the scene's collision bodies (atp.plan.obstacles.Obstacle list; the paper's objects stay when
        the world has them), with `exclude` naming bodies that do not collide with the arm -> {"bodies": [...]}."""
        box = self._command("scene", (list(obstacles), list(exclude)))
        if "error" in box:
            raise box["error"]
        return box

    def scene_state(self) -> dict:
        """{"bodies": names of the scene's collision bodies, "excluded": those that do not collide}."""
        with self._lock:
            return {"bodies": list(self._scene_names), "excluded": list(self._excluded)}

    def reset(self, positions=None) -> dict:
        """Cancel any motion and put the arm at positions (D,) rad (default: home), at rest."""
        if positions is None:
            q = self.robot.home.copy()
        else:
            q = np.asarray(positions, dtype=np.float64)
            if q.shape != (self.robot.dof,) or not np.all(np.isfinite(q)):
                raise InvalidArgumentError(f"positions must be {self.robot.dof} finite joint values (rad)",
                                           field="positions")
            if not self.robot.within_limits(q):
                raise InvalidArgumentError("positions are outside the joint limits", field="positions")
        return self._command("reset", q)

    def _command(self, name: str, arg) -> dict:
        self._check_alive()
        done, box = threading.Event(), {}
        with self._lock:
            self._commands.append((name, arg, done, box))
        if not done.wait(COMMAND_TIMEOUT_S):
            raise SimInternalError(f"the physics thread did not answer '{name}' within {COMMAND_TIMEOUT_S} s")
        return box

    def _check_alive(self) -> None:
        if self._failure is not None or not self._thread.is_alive():
            raise SimInternalError(f"the physics thread has stopped: {self._failure}")

    # --- physics thread ---------------------------------------------------------------------------
    def _run(self) -> None:
        try:
            world = World(self.robot, gui=self.cfg.gui, with_objects=shows_objects(self.cfg, self.robot))
        except pybullet.error as e:
            self._failure = e
            self._ready.set()
            return
        try:
            self._loop(world)
        except Exception as e:  # the thread's boundary: record it, fail the waiters with a typed error
            log.exception("physics thread failed")
            self._failure = e
            self._fail_motions(SimInternalError(f"the simulator failed: {type(e).__name__}: {e}"))
        finally:
            self._fail_motions(SimInternalError("the simulator is shutting down"))
            world.close()

    def _fail_motions(self, err: AtpError) -> None:
        with self._lock:
            motions = [m for m in (self._motion, self._pending) if m is not None]
            self._motion = self._pending = None
            chain = list(motions)
            while chain:                       # and the replacements scheduled after them
                m = chain.pop()
                if m.replacement is not None:
                    motions.append(m.replacement[1])
                    chain.append(m.replacement[1])
                    m.replacement = None
        for m in motions:
            m.error = err
            m.done.set()

    def _loop(self, world: World) -> None:
        dt = SIM_TIMESTEP_S
        zeros = np.zeros(self.robot.dof)
        hold = self.robot.home.copy()
        sim_t = 0.0
        pub_period = 1.0 / self.cfg.state_rate_hz
        next_pub = 0.0
        anchor_wall, anchor_sim = time.monotonic(), 0.0
        self._publish(world, sim_t)
        self._ready.set()
        while not self._shutdown.is_set():
            with self._lock:
                commands, self._commands = self._commands, []
                if self._motion is None and self._pending is not None and (
                        self._pending.unix_start is None or time.time() >= self._pending.unix_start - 0.5 * dt):
                    self._take(self._pending, sim_t)
                    self._pending = None
                motion = self._motion
            motion, hold = self._run_commands(world, commands, motion, hold, sim_t)
            in_trajectory = False
            if motion is not None:
                # PyBullet's position motor lands one step later at q_target + dt * qd_target: so the
                # reference of the step's start with its velocity arrives at the reference of its end.
                t_next = (motion.steps + 1) * dt
                in_trajectory = motion.steps < len(motion.q_grid) - 1
                q_ref, qd_ref = motion.reference(motion.steps) if in_trajectory else (motion.ref.end, zeros)
                q_expected = motion.reference(motion.steps + 1)[0]
                world.track(q_ref, qd_ref)
            else:
                world.track(hold, zeros)
            world.step()
            sim_t += dt
            q, qd = world.joint_state()
            with self._lock:
                self._q, self._qd = q, qd
            if motion is not None:
                motion, hold = self._after_step(world, motion, hold, q, q_expected, t_next, in_trajectory, sim_t)
            if sim_t >= next_pub - 0.5 * dt:
                self._publish(world, sim_t)
                next_pub += pub_period
            if self.cfg.realtime or motion is None:
                delay = anchor_wall + (sim_t - anchor_sim) - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                elif delay < -REALTIME_LAG_RESET_S:
                    anchor_wall, anchor_sim = time.monotonic(), sim_t
            else:
                anchor_wall, anchor_sim = time.monotonic(), sim_t

    def _take(self, motion: Motion, sim_t: float, unix_start: float | None = None) -> None:
        """The arm takes motion (under the lock): its clock starts (at unix_start: a replacement's is its
        owner's step of the takeover, so that the steps keep the unix times the plans were made for), it
        gets a new motion_id."""
        self._motion_id += 1
        motion.motion_id = self._motion_id
        motion.wall_start, motion.sim_start = time.perf_counter(), sim_t
        if unix_start is not None:
            motion.unix_start = unix_start
        elif motion.unix_start is None:
            motion.unix_start = time.time()
        self._motion = motion

    def _run_commands(self, world: World, commands: list, motion: Motion | None, hold: np.ndarray,
                      sim_t: float) -> tuple[Motion | None, np.ndarray]:
        """Stop, scene and reset, between two physics steps -> (the motion now, the posture held)."""
        for name, arg, done, box in commands:
            if name == "stop":
                q_now = world.joint_state()[0]
                box.update(stopped=motion is not None, positions=q_now.tolist())
                if motion is not None:
                    self._end(world, motion, sim_t, "cancelled")
                    motion = None
                hold = q_now
            elif name == "scene":
                try:
                    box.update(bodies=world.set_scene(*arg), excluded=sorted(world.excluded))
                    self.scene_obstacles = tuple(world.scene_obstacles)
                    with self._lock:
                        self._scene_names, self._excluded = list(world.scene_bodies), sorted(world.excluded)
                except AtpError as e:
                    box.update(error=e)
            elif name == "reset":
                if motion is not None:
                    self._end(world, motion, sim_t, "cancelled")
                    motion = None
                world.reset(arg)
                hold = np.array(arg)
                box.update(positions=hold.tolist())
            self._snapshot(world, sim_t)  # a state query right after the answer sees the change
            done.set()
        return motion, hold

    def _after_step(self, world: World, motion: Motion, hold: np.ndarray, q: np.ndarray, q_expected: np.ndarray,
                    t_next: float, in_trajectory: bool, sim_t: float) -> tuple[Motion | None, np.ndarray]:
        """Book one physics step of the motion; its end, or its replacement taking over -> (motion, hold)."""
        motion.steps += 1
        motion.t = t_next
        if in_trajectory:
            self._accumulate(motion, q, q_expected)
        if world.scene_bodies:
            self._record_contacts(motion, world.contacts())
        # A submit attaches a replacement to the current motion under the lock: the motion stops being current
        # in the same critical section that decides it ends, so that no replacement is attached to an ending one.
        with self._lock:
            nxt = motion.replacement
            replaced = nxt is not None and motion.steps >= nxt[0]
            ended = nxt is None and motion.t >= motion.ref.duration_s + self.cfg.settle_s - 0.5 * SIM_TIMESTEP_S
            if replaced:
                motion.replacement = None
                self._take(nxt[1], sim_t, motion.unix_start + nxt[0] * SIM_TIMESTEP_S)
            elif ended:
                self._motion = None
        if replaced:
            self._finish(world, motion, sim_t, cancelled=False, status="replaced")
            return nxt[1], hold
        if ended:
            self._finish(world, motion, sim_t, cancelled=False)
            return None, motion.ref.end.copy()
        return motion, hold

    def _end(self, world: World, motion: Motion, sim_t: float, status: str) -> None:
        """Cancel the running motion (its report) and the replacements scheduled after it (never taken)."""
        with self._lock:
            pending, motion.replacement = motion.replacement, None
            if self._motion is motion:
                self._motion = None              # no replacement can be attached to it from here on
        self._finish(world, motion, sim_t, cancelled=True)
        if pending is not None:
            self._drop_chain(pending[1], status)

    def _accumulate(self, m: Motion, q: np.ndarray, q_ref: np.ndarray) -> None:
        err = q - q_ref
        if m.sq_sum is None:
            m.sq_sum, m.abs_max = np.zeros_like(err), np.zeros_like(err)
        m.sq_sum += err**2
        np.maximum(m.abs_max, np.abs(err), out=m.abs_max)
        m.count += 1
        if m.t >= m.next_sample_t - 1e-9:
            m.sample_times.append(m.t)
            m.sample_positions.append(q.tolist())
            m.next_sample_t += 1.0 / REPORT_SAMPLE_HZ

    @staticmethod
    def _record_contacts(m: Motion, now: list) -> None:
        """Extend, open or close contact episodes with this step's contacts [(body, link, depth m)]."""
        seen = {}
        for body, link, depth in now:
            seen[(body, link)] = max(depth, seen.get((body, link), 0.0))
        for key, depth in seen.items():
            ep = m.open_contacts.get(key)
            if ep is None:
                m.open_contacts[key] = [m.t, m.t, depth]
            else:
                ep[1], ep[2] = m.t, max(ep[2], depth)
        for key in [k for k in m.open_contacts if k not in seen]:
            m.contact_log.append((key, m.open_contacts.pop(key)))

    @staticmethod
    def _contact_report(m: Motion) -> list[dict]:
        episodes = m.contact_log + list(m.open_contacts.items())
        out = [{"body": b, "link": l, "time_s": round(t0, 4), "end_s": round(t1, 4), "depth_m": d}
               for (b, l), (t0, t1, d) in episodes]
        out.sort(key=lambda c: (c["time_s"], c["body"], c["link"]))
        return out[:MAX_CONTACTS_REPORTED]

    def _finish(self, world: World, m: Motion, sim_t: float, cancelled: bool, status: str | None = None) -> None:
        """Write the execution report and release the waiter; the motion is no longer current. status:
        completed | cancelled | replaced (another trajectory took over)."""
        q, _ = world.joint_state()
        ee, ee_rot = world.ee_pose()
        dof = self.robot.dof
        rms = np.sqrt(m.sq_sum / m.count) if m.count else np.zeros(dof)
        mx = m.abs_max if m.abs_max is not None else np.zeros(dof)
        goal_err = float(np.linalg.norm(ee - m.goal_m))
        wall = time.perf_counter() - m.wall_start
        executed = sim_t - m.sim_start
        if not m.sample_times or m.sample_times[-1] < m.t - 1e-9:
            m.sample_times.append(m.t)
            m.sample_positions.append(q.tolist())
        m.report = {
            "robot": self.robot.name,
            "joint_names": list(self.robot.joint_names),
            "status": status or ("cancelled" if cancelled else "completed"),
            "cancelled": cancelled,
            "success": (not cancelled) and status is None and goal_err <= EXECUTION_GOAL_TOLERANCE_M,
            "motion_id": m.motion_id,
            "goal_tolerance_m": EXECUTION_GOAL_TOLERANCE_M,
            "tracking_rms_rad": rms.tolist(),
            "tracking_max_rad": mx.tolist(),
            "final_positions": q.tolist(),
            "final_ee_position_m": ee.tolist(),
            "goal_m": m.goal_m.tolist(),
            "goal_source": m.goal_source,
            "final_goal_error_m": goal_err,
            "final_orientation_error_rad": (None if m.traj.orientation is None else
                                            m.traj.orientation.error_rad(ee_rot)),
            "final_waypoint_error_m": float(np.linalg.norm(ee - self.robot.fk(m.traj.positions[-1]))),
            "start_offset_rad": float(np.abs(m.start_offset_rad).max()),
            "duration_s": m.ref.duration_s,
            "executed_s": executed,
            "settle_s": max(0.0, min(self.cfg.settle_s, m.t - m.ref.duration_s)),
            "wall_s": wall,
            "sim_seconds_per_wall_second": executed / wall if wall > 0 else None,
            "realtime": self.cfg.realtime,
            "executed": {"time_from_start": m.sample_times, "positions": m.sample_positions},
            "contacts": self._contact_report(m),
            "scene_bodies": sorted(world.scene_bodies),
            "excluded": sorted(world.excluded),
        }
        with self._lock:
            if self._motion is m:
                self._motion = None
        m.done.set()

    def _publish(self, world: World, sim_t: float) -> None:
        state = self._snapshot(world, sim_t)
        if self.on_state is not None:
            self.on_state(state)

    def _snapshot(self, world: World, sim_t: float) -> dict:
        """Refresh the state answered to queries -> it."""
        q, qd = world.joint_state()
        pos, rot = world.ee_pose()
        with self._lock:
            moving = self._motion is not None
            m = self._motion
            ref_q, ref_qd = m.reference(m.steps) if m is not None else (q, np.zeros_like(q))
            self._state = state = {
                "robot": self.robot.name,
                "sim_time_s": sim_t,
                "joint_names": list(self.robot.joint_names),
                "positions": q.tolist(),
                "velocities": qd.tolist(),
                "ee_position_m": pos.tolist(),
                "ee_rotation": rot.tolist(),
                "moving": moving,
                "state_rate_hz": self.cfg.state_rate_hz,
                "motion_id": self._motion_id,
                "reference": {"positions": np.asarray(ref_q).tolist(), "velocities": np.asarray(ref_qd).tolist()},
                "unix_time_s": time.time(),
            }
        return state

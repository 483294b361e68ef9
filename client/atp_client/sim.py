"""Client side of the simulated arm (`atp-sim up`): execute a plan, read the arm's state, stop, reset,
render. Torch-free: zenoh, pydantic, numpy only. Every function takes an open zenoh session.

Keys, under `<prefix>/sim/<robot>/`: `execute`, `state` (published and queryable), `stop`, `reset`,
`render` (docs/sim.md). Every arm, the simulator and the ROS 2 bridge (`atp-ros2 up`) alike, also
answers `<prefix>/arm/<name>/{execute,state,stop}` with the same payloads: pass `arm=NAME` to
execute, state, stop, wait_for_sim and subscribe_state to use those keys. Errors come back as
`reply_err` {"code", "message", "field"} and are raised as the client's typed errors (atp_client.errors).
"""

from __future__ import annotations

import json
import time
from typing import Any, Callable

import numpy as np
import zenoh
from pydantic import BaseModel, ConfigDict, ValidationError

from atp_client.errors import (InternalError, ProtocolError, ServiceTimeout, ServiceUnavailable, no_answer_message,
                               service_error)
from atp_client.wire import DISCOVERY_WAIT_S

JSON_ENCODING = "application/json"
DISCOVERY_RETRY_S = 0.02           # between the repeats of a query that found no route (see _query)
DEFAULT_TIMEOUT_S = 5.0
EXECUTE_TIMEOUT_MARGIN_S = 30.0    # on top of the trajectory's duration (the sim replies when it ends)
TRAJECTORY_FIELDS = ("joint_names", "positions", "velocities", "time_from_start", "goal", "goal_orientation",
                     "start_time_unix_s")


class ExecutedMotion(BaseModel):
    """The measured joints during the motion, sampled: time_from_start (N,) s, positions (N, D) rad."""

    time_from_start: list[float]
    positions: list[list[float]]


class Contact(BaseModel):
    """A contact episode between the arm and a scene body: from time_s to end_s (s into the motion),
    deepest penetration depth_m (m, PyBullet's)."""

    body: str
    link: str
    time_s: float
    end_s: float
    depth_m: float


class ExecutionReport(BaseModel):
    """What the simulated arm did with one trajectory. Per-joint figures are (D,), in joint_names order."""

    model_config = ConfigDict(extra="allow")

    robot: str
    joint_names: list[str]
    status: str                          # completed | cancelled | replaced (another trajectory took over)
    cancelled: bool
    success: bool                        # completed and final_goal_error_m <= goal_tolerance_m
    goal_tolerance_m: float
    tracking_rms_rad: list[float]
    tracking_max_rad: list[float]
    final_positions: list[float]
    final_ee_position_m: list[float]
    goal_m: list[float]
    goal_source: str                     # plan (its `goal`) | last_waypoint (FK of it)
    final_goal_error_m: float
    final_orientation_error_rad: float | None = None   # with the plan's goal_orientation: the hand against it (rad)
    final_waypoint_error_m: float
    start_offset_rad: float              # the largest joint offset of the arm from the first waypoint
    duration_s: float                    # the trajectory's
    executed_s: float                    # simulated time the execution took, settle phase included
    settle_s: float
    wall_s: float
    sim_seconds_per_wall_second: float | None
    realtime: bool
    executed: ExecutedMotion
    contacts: list[Contact] = []         # arm vs scene bodies during the motion (settle included)
    scene_bodies: list[str] = []
    excluded: list[str] = []
    motion_id: int | None = None         # the arm's id of this motion (None: replaced before it was taken)


class SimState(BaseModel):
    """One state message: positions (D,) rad, velocities (D,) rad/s, ee_position_m (3,),
    ee_rotation (3, 3) rows, sim_time_s of simulated time."""

    robot: str
    sim_time_s: float
    joint_names: list[str]
    positions: list[float]
    velocities: list[float]
    ee_position_m: list[float]
    ee_rotation: list[list[float]]
    moving: bool
    state_rate_hz: float
    motion_id: int = 0                   # of the last trajectory the arm took (a new one for each, replacements too)
    reference: dict | None = None        # {"positions", "velocities"} the arm is commanded to now
    unix_time_s: float | None = None


class ReferenceState(BaseModel):
    """The arm's reference at a time (state?at=<unix s>): what a trajectory that takes over then starts
    from. remaining_s: how long the reference moves on from then (0 at rest)."""

    model_config = ConfigDict(extra="allow")

    positions: list[float]
    velocities: list[float]
    motion_id: int
    moving: bool
    remaining_s: float
    at_unix_s: float


def sim_key(prefix: str, robot: str, leaf: str) -> str:
    return f"{prefix}/sim/{robot}/{leaf}"


def arm_key(prefix: str, arm: str, leaf: str) -> str:
    return f"{prefix}/arm/{arm}/{leaf}"


def _key(prefix: str, robot: str | None, leaf: str, arm: str | None) -> str:
    """The arm's key (`arm` given) or the simulator's."""
    if arm is not None:
        return arm_key(prefix, arm, leaf)
    if robot is None:
        raise ValueError("name the simulated robot or the arm (arm=...)")
    return sim_key(prefix, robot, leaf)


def _plain(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def trajectory_payload(plan: Any) -> dict:
    """The fields the simulator reads, from a plan reply (dict or pydantic model), a PlanResult-like
    object (attributes), or a bare {"positions", "time_from_start"}; numpy arrays become lists."""
    if isinstance(plan, BaseModel):
        plan = plan.model_dump()
    if isinstance(plan, dict):
        get = plan.get
    else:
        def get(name, default=None):
            return getattr(plan, name, default)
    doc = {k: _plain(get(k)) for k in TRAJECTORY_FIELDS if get(k) is not None}
    for k in ("positions", "time_from_start"):
        if k not in doc:
            raise ValueError(f"a trajectory needs '{k}'")
    return doc


def _query(session: zenoh.Session, key: str, payload: bytes | None, timeout: float) -> tuple[bytes, str]:
    """One query, one answer -> (bytes, encoding); raises the typed error of a reply_err. A query that
    ends at once with no reply (no route to the key yet: a session just opened) is asked again for up to
    DISCOVERY_WAIT_S before ServiceUnavailable (an arm answers, so nothing reached it and a repeat is safe)."""
    kwargs = {"timeout": timeout}
    if payload is not None:
        kwargs.update(payload=payload, encoding=JSON_ENCODING)
    t0 = time.monotonic()
    while True:
        for reply in session.get(key, **kwargs):
            if reply.ok is not None:
                return reply.ok.payload.to_bytes(), str(reply.ok.encoding)
            raw = reply.err.payload.to_bytes()
            try:
                err = json.loads(raw)
            except (json.JSONDecodeError, UnicodeDecodeError):
                raise ProtocolError(f"{key}: error reply is not JSON: {raw[:200]!r}") from None
            raise service_error(err if isinstance(err, dict) else {"message": str(err)})
        elapsed = time.monotonic() - t0
        if elapsed >= timeout * 0.99:
            raise ServiceTimeout(f"{key}: no answer within {timeout} s")
        if elapsed >= min(DISCOVERY_WAIT_S, timeout):
            break
        time.sleep(DISCOVERY_RETRY_S)
        kwargs["timeout"] = max(timeout - (time.monotonic() - t0), 0.01)
    runner = "`atp-sim up` or `atp-ros2 up --name ...`" if "/arm/" in key else "`atp-sim up --robot ...`"
    raise ServiceUnavailable(no_answer_message(key, f"is {runner} running, with matching zenoh settings?"))


def _json(raw: bytes, key: str) -> dict:
    try:
        return json.loads(raw)
    except (json.JSONDecodeError, UnicodeDecodeError):
        raise ProtocolError(f"{key}: reply is not JSON: {raw[:200]!r}") from None


def execute(session: zenoh.Session, prefix: str, robot: str | None, plan_or_trajectory: Any,
            timeout: float | None = None, *, arm: str | None = None) -> ExecutionReport:
    """Send a trajectory to the simulated arm (or, with arm=NAME, to <prefix>/arm/NAME/execute: the
    simulator or a ROS 2 arm) and wait for its execution report. The arm checks it first (joint names
    and count, joint and velocity limits, the start within tolerance of the arm) and refuses an unsafe
    one with InvalidArgument, without moving. timeout default: the trajectory's duration plus
    EXECUTE_TIMEOUT_MARGIN_S (enough for real time)."""
    doc = trajectory_payload(plan_or_trajectory)
    if timeout is None:
        times = doc["time_from_start"]
        timeout = float(times[-1] - times[0]) + EXECUTE_TIMEOUT_MARGIN_S if len(times) else DEFAULT_TIMEOUT_S
    key = _key(prefix, robot, "execute", arm)
    raw, _ = _query(session, key, json.dumps(doc).encode(), timeout)
    try:
        return ExecutionReport.model_validate(_json(raw, key))
    except ValidationError as e:
        raise ProtocolError(f"{key}: reply is not an execution report: {e}") from None


def state(session: zenoh.Session, prefix: str, robot: str | None, timeout: float = DEFAULT_TIMEOUT_S, *,
          arm: str | None = None) -> SimState:
    """The arm's latest state (asked for, not waited for on the stream)."""
    key = _key(prefix, robot, "state", arm)
    raw, _ = _query(session, key, None, timeout)
    try:
        return SimState.model_validate(_json(raw, key))
    except ValidationError as e:
        raise ProtocolError(f"{key}: reply is not a state: {e}") from None


def reference_at(session: zenoh.Session, prefix: str, robot: str | None, unix_s: float,
                 timeout: float = DEFAULT_TIMEOUT_S, *, arm: str | None = None) -> ReferenceState:
    """The arm's reference state at unix time unix_s (`state?at=`): where a trajectory sent with
    start_time_unix_s = unix_s must start, position and velocity."""
    key = _key(prefix, robot, "state", arm)
    raw, _ = _query(session, f"{key}?at={unix_s!r}", None, timeout)
    try:
        return ReferenceState.model_validate(_json(raw, key))
    except ValidationError as e:
        raise ProtocolError(f"{key}: reply is not a reference state: {e}") from None


def wait_for_sim(session: zenoh.Session, prefix: str, robot: str | None, timeout: float = 30.0, *,
                 arm: str | None = None) -> SimState:
    """Poll `state` until the simulator (or the arm) answers (it takes a few seconds to start; a ROS 2
    arm answers an error until its first joint state: that is waited for too)."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            return state(session, prefix, robot, timeout=1.0, arm=arm)
        except (ServiceUnavailable, ServiceTimeout, InternalError):
            if time.monotonic() > deadline:
                raise
            time.sleep(0.1)


def stop(session: zenoh.Session, prefix: str, robot: str | None, timeout: float = DEFAULT_TIMEOUT_S, *,
         arm: str | None = None) -> dict:
    """Halt a running motion at once -> {"stopped": bool (a motion was running), "positions": [D]}."""
    key = _key(prefix, robot, "stop", arm)
    return _json(_query(session, key, None, timeout)[0], key)


def reset(session: zenoh.Session, prefix: str, robot: str, positions=None, obstacles=None, exclude=None,
          timeout: float = DEFAULT_TIMEOUT_S) -> dict:
    """Cancel any motion and put the arm at positions (D,) rad (default: its home) -> {"positions": [D]};
    with obstacles (wire obstacle dicts) and/or exclude (body names), the scene is replaced too."""
    key = sim_key(prefix, robot, "reset")
    doc = {}
    if positions is not None:
        doc["positions"] = _plain(positions)
    if obstacles is not None:
        doc["obstacles"] = _plain(list(obstacles))
    if exclude is not None:
        doc["exclude"] = list(exclude)
    payload = json.dumps(doc).encode() if doc else None
    return _json(_query(session, key, payload, timeout)[0], key)


def scene(session: zenoh.Session, prefix: str, robot: str, obstacles=None, exclude=(),
          timeout: float = DEFAULT_TIMEOUT_S) -> dict:
    """Replace the simulator's scene bodies (the paper's objects stay) with obstacles (wire obstacle dicts);
    bodies named in exclude do not collide with the arm -> {"bodies": [...], "excluded": [...]}.
    Without obstacles: read what the scene holds."""
    key = sim_key(prefix, robot, "scene")
    payload = (None if obstacles is None else
               json.dumps({"obstacles": _plain(list(obstacles)), "exclude": list(exclude)}).encode())
    return _json(_query(session, key, payload, timeout)[0], key)


def render(session: zenoh.Session, prefix: str, robot: str, plan: Any, report: ExecutionReport | dict | None = None,
           title: str | None = None, timeout: float = 30.0) -> bytes:
    """PNG bytes of a plan (and of the executed motion when a report is given), drawn by the simulator."""
    doc: dict = {"plan": trajectory_payload(plan)}
    if report is not None:
        doc["executed"] = report.model_dump() if isinstance(report, BaseModel) else report
    if title:
        doc["title"] = title
    raw, _ = _query(session, sim_key(prefix, robot, "render"), json.dumps(doc).encode(), timeout)
    return raw


def subscribe_state(session: zenoh.Session, prefix: str, robot: str | None, callback: Callable[[SimState], None],
                    *, arm: str | None = None):
    """Subscribe to the state stream; callback(SimState) per message. Undeclare (or close the session)
    to end it. Returns the zenoh Subscriber."""
    def on_sample(sample: zenoh.Sample) -> None:
        callback(SimState.model_validate_json(sample.payload.to_bytes()))
    return session.declare_subscriber(_key(prefix, robot, "state", arm), on_sample)


# --- used by Client and the `atp` CLI ----------------------------------------------------------------
def plan_and_execute(client, goal, c=0, z=None, *, robot: str | None, timeout: float | None = None,
                     arm: str | None = None, **plan_options):
    """Plan from where the arm is (its current joints as the start constraint) and execute it.
    client: an atp_client Client (its `session`, `prefix` and `plan`). Returns (Plan, ExecutionReport)."""
    q_now = state(client.session, client.prefix, robot, arm=arm).positions
    plan = client.plan(goal, c, z, start=q_now, **plan_options)
    return plan, execute(client.session, client.prefix, robot, plan, timeout, arm=arm)


def report_summary(report: ExecutionReport) -> str:
    where = (f"arm {report.robot} ({report.interface} interface)" if getattr(report, "interface", None)
             else f"the simulated {report.robot}")
    return (f"executed on {where}: {report.status}, final end-effector "
            f"{(np.round(report.final_ee_position_m, 4) + 0.0).tolist()} m, {report.final_goal_error_m * 1000:.3f} mm from the "
            f"goal; tracking RMS {max(report.tracking_rms_rad):.2e} rad (max {max(report.tracking_max_rad):.2e} rad, "
            f"worst joint); {report.duration_s:.2f} s trajectory + {report.settle_s:.2f} s settle in "
            f"{report.wall_s:.2f} s wall")


def execute_and_render(client, plan, robot: str | None, do_execute: bool, png_path=None,
                       timeout: float | None = None, arm: str | None = None) -> ExecutionReport | None:
    """What `atp plan --execute --png FILE` does after planning: execute on the simulator, or on the arm
    `arm` (when asked), and write a PNG of the plan and the executed motion (drawn by the simulator of
    `robot`: a picture needs one running)."""
    report = execute(client.session, client.prefix, robot, plan, timeout, arm=arm) if do_execute else None
    if png_path is not None:
        png = render(client.session, client.prefix, robot, plan, report,
                     title=f"c={getattr(plan, 'c', '?')}" + (f", {report.status}" if report else ""))
        with open(png_path, "wb") as f:
            f.write(png)
    return report

"""Following a moving goal: every new goal put on a key is planned from the arm's reference state a lead
time ahead (its position and velocity: constraints.start and start_velocity) and sent to the arm to take
over at that instant (start_time_unix_s), so the arm changes course without stopping and without a jolt.
A replan goes on with the taught motion from where the arm is in it (constraints.start_phase: the share of
the motion done, which the follower keeps for the motions it sent) in the time that remains of it.

Latest wins: the subscriber only keeps the newest goal, and one plan is in flight at a time, so a goal key
flooded faster than plans take stays a single slot, never a queue. A message equal to the one before it is a
repeat and is not planned again (a goal published at a fixed rate while it stands still is planned once;
a message routed to the follower twice is planned once). A goal the service refuses (or a plan
the arm refuses) leaves the current motion running, and is reported.

    follower = Follower(client, goal_key="perception/bottle", arm="lwr4", c=1)
    with follower:                  # its thread plans until stopped
        ...

The goal message: {"goal": [x, y, z]} (m, base frame) with optional "c", "z", "goal_orientation",
"goal_axis" (as the plan request's), or a bare list [x, y, z]. Units: s, m, rad.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import zenoh

from atp_client import sim
from atp_client.errors import AtpClientError, ServiceError

DEFAULT_LEAD_S = 0.06           # plan from the reference this far ahead: the plan's round trip fits in it
DEFAULT_MIN_INTERVAL_S = 0.02   # at most one replan this often
MIN_DURATION_S = 0.3            # a replan takes at least this long (the remaining time of a motion ending now)
REFUSAL_WAIT_S = 0.03           # an arm's refusal comes back at once; after this without one, the plan is taken
MAX_START_PHASE = 0.98          # the service's bound on constraints.start_phase


@dataclass
class FollowEvent:
    """One replan: the goal (3,) m, when its message arrived (unix s), the plan's round trip (ms), the
    outcome ("taken", "refused": by the service or the arm, "error"), when it takes over (unix s), and
    the message of a refusal."""

    goal: list[float]
    received_unix_s: float
    plan_ms: float | None
    outcome: str
    takeover_unix_s: float | None = None
    message: str = ""
    seq: int = 0

    def line(self) -> str:
        g = ",".join(f"{v:.3f}" for v in self.goal)
        ms = "-" if self.plan_ms is None else f"{self.plan_ms:.1f} ms"
        tail = f": {self.message}" if self.message else ""
        return f"goal {g}  plan {ms}  {self.outcome}{tail}"


@dataclass(frozen=True)
class SentPlan:
    """A trajectory sent to take over at start_unix_s: times (T,) s from its start, positions and
    velocities (T, D). Its reference is the cubic Hermite curve through them, as the arm follows it (it
    starts exactly at the reference it was planned from, so the arm adds no start offset). start_phase: the
    phase of the taught motion it goes on from (0: a whole motion)."""

    times: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    start_unix_s: float
    start_phase: float = 0.0

    def phase_at(self, unix_s: float) -> float:
        """The phase of the taught motion at unix time unix_s: start_phase at its start, 1 at its end."""
        done = np.clip((unix_s - self.start_unix_s) / self.times[-1], 0.0, 1.0)
        return float(self.start_phase + (1.0 - self.start_phase) * done)

    def at(self, unix_s: float) -> tuple[np.ndarray, np.ndarray, float]:
        """(position (D,) rad, velocity (D,) rad/s, seconds left) of the reference at unix time unix_s; held
        at the end, at rest, after it."""
        t = unix_s - self.start_unix_s
        if t >= self.times[-1]:
            return self.positions[-1], np.zeros_like(self.positions[-1]), 0.0
        k = int(np.clip(np.searchsorted(self.times, t, side="right") - 1, 0, len(self.times) - 2))
        h = self.times[k + 1] - self.times[k]
        s = (t - self.times[k]) / h
        p0, p1, m0, m1 = self.positions[k], self.positions[k + 1], self.velocities[k] * h, self.velocities[k + 1] * h
        q = ((2 * s**3 - 3 * s**2 + 1) * p0 + (s**3 - 2 * s**2 + s) * m0 + (-2 * s**3 + 3 * s**2) * p1
             + (s**3 - s**2) * m1)
        dq = ((6 * s**2 - 6 * s) * p0 + (3 * s**2 - 4 * s + 1) * m0 + (-6 * s**2 + 6 * s) * p1 + (3 * s**2 - 2 * s) * m1)
        return q, dq / h, float(self.times[-1] - t)


def parse_goal(payload: bytes) -> dict:
    """A goal message -> {"goal": [3 floats], and any of "c", "z", "goal_orientation", "goal_axis"};
    ValueError when it is neither form."""
    doc = json.loads(payload)
    if isinstance(doc, list):
        doc = {"goal": doc}
    if not isinstance(doc, dict) or "goal" not in doc:
        raise ValueError("a goal message is {\"goal\": [x, y, z], ...} or [x, y, z]")
    goal = [float(v) for v in doc["goal"]]
    if len(goal) != 3:
        raise ValueError("goal must be 3 numbers (m)")
    out = {"goal": goal}
    for k in ("c", "z", "goal_orientation", "goal_axis"):
        if k in doc:
            out[k] = doc[k]
    return out


@dataclass
class Follower:
    """Follows the goals put on goal_key with the arm `arm` (<prefix>/arm/<arm>/), or the simulated
    `robot` (<prefix>/sim/<robot>/). c, z, model, and the plan options are the defaults a goal message
    may override. duration_s: each replan's duration (default: what remains of the arm's motion, at
    least MIN_DURATION_S; at rest, the service's default). phase: a replan of a motion this follower sent
    goes on with the taught motion from its phase there (False: each replan is a whole motion from the
    arm's state). on_event: called with each FollowEvent."""

    client: object
    goal_key: str
    arm: str | None = None
    robot: str | None = None
    c: int = 0
    z: Sequence[float] | None = None
    model: str | None = None
    lead_s: float = DEFAULT_LEAD_S
    min_interval_s: float = DEFAULT_MIN_INTERVAL_S
    duration_s: float | None = None
    phase: bool = True
    on_event: Callable[[FollowEvent], None] | None = None
    plan_options: dict = field(default_factory=dict)

    def __post_init__(self):
        if (self.arm is None) == (self.robot is None):
            raise ValueError("follow the arm `arm` or the simulated `robot`: exactly one")
        if not (0.0 <= self.lead_s <= 5.0) or not (0.0 <= self.min_interval_s <= 5.0):
            raise ValueError("lead_s and min_interval_s must be in [0, 5] s")
        self._lock = threading.Lock()
        self._latest: tuple[int, dict, float] | None = None       # (seq, goal message, received unix s)
        self._seq = 0
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._sub = None
        self.events: list[FollowEvent] = []
        self.ignored_messages = 0      # not a goal message
        self.repeated_messages = 0     # equal to the message before it
        self._previous: dict | None = None
        self._sent: SentPlan | None = None        # the last replacement sent (the arm's reference from its start)

    # --- lifecycle -------------------------------------------------------------------------------------
    def start(self) -> "Follower":
        """Subscribe and start planning; a started follower is left as it is."""
        if self._thread is not None:
            return self
        self._sub = self.client.session.declare_subscriber(self.goal_key, self._on_goal)
        self._thread = threading.Thread(target=self._run, name="atp-follow", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._sub is not None:
            self._sub.undeclare()
            self._sub = None
        if self._thread is not None:
            self._thread.join(timeout=10.0)

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    # --- goals in --------------------------------------------------------------------------------------
    def _on_goal(self, sample: zenoh.Sample) -> None:
        try:
            msg = parse_goal(sample.payload.to_bytes())
        except (ValueError, TypeError):
            self.ignored_messages += 1
            return
        with self._lock:
            if msg == self._previous:
                self.repeated_messages += 1
                return
            self._previous = msg
            self._seq += 1
            self._latest = (self._seq, msg, time.time())          # latest wins: one slot
        self._wake.set()

    def _take_latest(self) -> tuple[int, dict, float] | None:
        with self._lock:
            latest, self._latest = self._latest, None
            self._wake.clear()
        return latest

    # --- replans ---------------------------------------------------------------------------------------
    def _run(self) -> None:
        last = 0.0
        while not self._stop.is_set():
            self._wake.wait(0.5)
            if self._stop.is_set():
                break
            wait = last + self.min_interval_s - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            latest = self._take_latest()
            if latest is None:
                continue
            last = time.monotonic()
            event = self.replan(*latest)
            self.events.append(event)
            if self.on_event is not None:
                self.on_event(event)

    def replan(self, seq: int, msg: dict, received: float) -> FollowEvent:
        """Plan for one goal message from the arm's reference lead_s ahead and send it to take over then."""
        session, prefix = self.client.session, self.client.prefix
        takeover = time.time() + self.lead_s
        try:
            ref = sim.reference_at(session, prefix, self.robot, takeover, arm=self.arm)
        except AtpClientError as e:
            return FollowEvent(msg["goal"], received, None, "error", message=f"arm state: {e}", seq=seq)
        q, qd, moving, remaining = ref.positions, ref.velocities, ref.moving, ref.remaining_s
        sent = self._sent
        ours = sent is not None and sent.start_unix_s <= takeover < sent.start_unix_s + sent.times[-1]
        if ours:
            # the last replacement sent takes over before then: its reference, which the arm may not have
            # registered yet (its queries are answered on threads of their own)
            q, qd, remaining = sent.at(takeover)
            moving = True
        constraints = {"start": list(q)}
        phase = sent.phase_at(takeover) if ours and self.phase else 0.0
        if moving:
            constraints["start_velocity"] = list(qd)
            if phase > 0.0:
                constraints["start_phase"] = min(phase, MAX_START_PHASE)
        duration = self.duration_s
        if duration is None and moving:
            duration = max(remaining, MIN_DURATION_S)
        extra = {k: msg[k] for k in ("goal_orientation", "goal_axis") if k in msg}
        t0 = time.perf_counter()
        try:
            plan = self.client.plan(msg["goal"], c=msg.get("c", self.c), z=msg.get("z", self.z), model=self.model,
                                    duration_s=duration, **constraints, **extra, **self.plan_options)
        except ServiceError as e:
            return FollowEvent(msg["goal"], received, (time.perf_counter() - t0) * 1e3, "refused",
                               message=f"{e.code}: {e}", seq=seq)
        plan_ms = (time.perf_counter() - t0) * 1e3
        doc = sim.trajectory_payload(plan)
        doc["start_time_unix_s"] = takeover          # at rest too: the arm holds until then (as a JTC does)
        late = FollowEvent(msg["goal"], received, plan_ms, "refused", seq=seq)
        sent = SentPlan(plan.time_from_start, plan.positions, plan.velocities, takeover,
                        constraints.get("start_phase", 0.0))
        refusal = self._send(doc, late, sent)
        if refusal is not None:
            return FollowEvent(msg["goal"], received, plan_ms, "refused", message=f"arm: {refusal}", seq=seq)
        self._sent = sent
        return FollowEvent(msg["goal"], received, plan_ms, "taken", takeover, seq=seq)

    def _send(self, doc: dict, late: FollowEvent, sent: "SentPlan | None") -> str | None:
        """Send a trajectory to the arm without waiting for its motion -> the arm's refusal, or None when it
        did not refuse within REFUSAL_WAIT_S (the execute's report comes when the motion ends or is replaced;
        a refusal after that is reported as the event `late`)."""
        box: dict = {}
        done = threading.Event()
        lock = threading.Lock()

        def execute():
            try:
                box["report"] = sim.execute(self.client.session, self.client.prefix, self.robot, doc, arm=self.arm)
            except AtpClientError as e:
                if self._stop.is_set():
                    done.set()                       # the follower stopped (its session may be closing)
                    return
                with lock:
                    box["error"] = f"{getattr(e, 'field', None) or ''} {e}".strip()
                    reported = box.get("answered", False)
                if reported:
                    if self._sent is sent:
                        self._sent = None            # the arm did not take it: its reference is the arm's again
                    late.message = f"arm (after {REFUSAL_WAIT_S * 1e3:.0f} ms): {box['error']}"
                    self.events.append(late)
                    if self.on_event is not None:
                        self.on_event(late)
            done.set()

        threading.Thread(target=execute, name="atp-follow-execute", daemon=True).start()
        done.wait(REFUSAL_WAIT_S)
        with lock:
            box["answered"] = True
            return box.get("error")

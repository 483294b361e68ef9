"""The thin client: plan, stream plans, encode, list models, over Zenoh. No torch.

Instances announce themselves with liveliness tokens `<prefix>/alive/<id>`; the client keeps the live set,
sends each query to the next instance in turn on its own key `<prefix>/instance/<id>/...` (zenoh does
not spread queries over replicas of one queryable), and when an instance gives no answer (it died, the
attempt timed out, or it refused with a retryable error) it marks it suspect and sends the query to a
live instance that query has not tried yet; the shared key only when none is left. An attempt that is
still waiting, with nothing received, when its instance's liveliness token goes is abandoned at once
for another live instance: zenoh can leave a get that was routed to a replica just as it died waiting
for its whole timeout. A stream fails over only while nothing of it has arrived.
Every get uses ConsolidationMode.NONE so that each plan of a stream arrives as its own reply.
"""

from __future__ import annotations

import itertools
import threading
import time
from collections.abc import Iterator, Sequence

import zenoh

from atp_client import codec
from atp_client import reach
from atp_client.errors import (CONNECT_HINT, ConnectError, ProtocolError, ServiceError, ServiceTimeout, ServiceUnavailable,
                               UnknownModel, no_answer_message, service_error)
from atp_client.plan import Encoding, Plan
from atp_client.wire import DEFAULT_PREFIX, DISCOVERY_WAIT_S, alive_key, instance_key, key
from atp_client.zconfig import ZenohSettings

DEFAULT_TIMEOUT_S = 10.0
SUSPECT_S = 2.0               # an instance that gave no answer is skipped this long (liveliness usually drops it)
ZENOH_TIMEOUT_PAYLOAD = b"Timeout"


class _Attempt:
    """One get of one query to one instance, while it runs: cancelled when the instance's liveliness token
    goes before anything has arrived and the query has a live instance left to try."""

    __slots__ = ("instance", "tried", "token", "got", "left")

    def __init__(self, instance: str | None, tried: set[str]):
        self.instance, self.tried = instance, tried
        self.token = zenoh.CancellationToken()
        self.got = 0            # replies handed on (ok, or a non-retryable error)
        self.left = False       # cancelled because the instance left liveliness


class Client:
    """A session to the atp planning service.

    Zenoh settings as zenoh's tools name them (mode, listen, connect, multicast_scouting, config_file),
    or a ready ZenohSettings. `session` and `prefix` are public for modules that build on the client
    (atp_client.sim). Use as a context manager, or call close(): an open session keeps a process alive.
    """

    def __init__(self, mode: str | None = None, listen: Sequence[str] = (), connect: Sequence[str] = (),
                 multicast_scouting: bool | None = None, config_file: str | None = None, *,
                 settings: ZenohSettings | None = None, prefix: str = DEFAULT_PREFIX,
                 timeout_s: float = DEFAULT_TIMEOUT_S, attempts: int = 3, fmt: str = "msgpack"):
        if attempts < 1:
            raise ValueError("attempts must be >= 1")
        if fmt not in ("json", "msgpack"):
            raise ValueError("fmt must be 'json' or 'msgpack'")
        self.settings = settings or ZenohSettings(mode=mode, listen=tuple(listen), connect=tuple(connect),
                                                  multicast_scouting=multicast_scouting, config_file=config_file)
        self.prefix = prefix
        self.timeout_s = timeout_s
        self.attempts = attempts
        self.fmt = fmt
        self._lock = threading.Lock()
        self._alive: set[str] = set()
        self._suspect: dict[str, float] = {}
        self._inflight: dict[str, set[_Attempt]] = {}
        self._rr = itertools.count()
        self._opened_s = time.monotonic()
        try:
            self.session = zenoh.open(self.settings.to_config())
        except zenoh.ZError as e:
            raise ConnectError(f"cannot open a zenoh session: {e}; {CONNECT_HINT} (settings: {self.settings})") from None
        self._alive_sub = self.session.liveliness().declare_subscriber(alive_key(prefix), self._on_alive, history=True)

    # --- lifecycle -------------------------------------------------------------------------------------
    def close(self) -> None:
        if not self.session.is_closed():
            self._alive_sub.undeclare()
            self.session.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # --- instances -------------------------------------------------------------------------------------
    def _on_alive(self, sample: zenoh.Sample) -> None:
        instance = str(sample.key_expr).rsplit("/", 1)[-1]
        doomed: list[_Attempt] = []
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._alive.add(instance)
                self._suspect.pop(instance, None)
            else:
                self._alive.discard(instance)
                # Only while nothing has arrived, and only when another live instance can take the query:
                # an instance stopping on SIGTERM withdraws its token first and still answers what it has.
                for a in self._inflight.get(instance, ()):
                    if a.got == 0 and self._alive - a.tried:
                        a.left = True
                        doomed.append(a)
        for a in doomed:
            a.token.cancel()

    @property
    def instances(self) -> list[str]:
        """Live service instances (by liveliness token)."""
        with self._lock:
            return sorted(self._alive)

    def wait_for_service(self, timeout_s: float = 10.0, count: int = 1) -> list[str]:
        """Block until `count` instances are alive; ServiceUnavailable after timeout_s."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            live = self.instances
            if len(live) >= count:
                return live
            time.sleep(0.02)
        raise ServiceUnavailable(f"{len(self.instances)} of {count} atp service instance(s) alive under "
                                 f"{alive_key(self.prefix)} after {timeout_s} s (zenoh settings: {self.settings})")

    def _wait_for_discovery(self) -> None:
        """First queries: give the liveliness tokens DISCOVERY_WAIT_S after opening to arrive."""
        if not self._alive and time.monotonic() - self._opened_s < DISCOVERY_WAIT_S:
            end = self._opened_s + DISCOVERY_WAIT_S
            while not self._alive and time.monotonic() < end:
                time.sleep(0.01)

    def _next_target(self, name: str, tried: set[str], shared_tried: bool, n: int) -> tuple[str, str | None] | None:
        """(key, instance) of the next attempt of a query that has tried the instances `tried`, chosen as
        the attempt starts (so it sees what other queries learnt meanwhile): a live instance not tried yet,
        those not suspect first, round robin from n; then the shared key, once; None when none is left."""
        now = time.monotonic()
        with self._lock:
            untried = self._alive - tried
            fresh = sorted(i for i in untried if self._suspect.get(i, 0.0) <= now)
            candidates = fresh or sorted(untried)
        if candidates:
            instance = candidates[n % len(candidates)]
            return instance_key(self.prefix, instance, name), instance
        return None if shared_tried else (key(self.prefix, name), None)

    def _mark_suspect(self, instance: str | None) -> None:
        if instance is not None:
            with self._lock:
                self._suspect[instance] = time.monotonic() + SUSPECT_S

    def _track(self, attempt: _Attempt) -> None:
        if attempt.instance is None:
            return
        with self._lock:
            self._inflight.setdefault(attempt.instance, set()).add(attempt)
            gone = attempt.instance not in self._alive and bool(self._alive - attempt.tried)
            attempt.left = gone
        if gone:                       # its token went between the choice and now
            attempt.token.cancel()

    def _count_reply(self, attempt: _Attempt) -> bool:
        """Count a reply to hand on; False when the attempt was abandoned before its first one (the
        query goes to another instance instead). Under the lock, as _on_alive decides on got == 0."""
        if attempt.got:
            attempt.got += 1
            return True
        with self._lock:
            if attempt.left:
                return False
            attempt.got = 1
            return True

    def _untrack(self, attempt: _Attempt) -> None:
        if attempt.instance is None:
            return
        with self._lock:
            running = self._inflight.get(attempt.instance)
            if running is not None:
                running.discard(attempt)
                if not running:
                    del self._inflight[attempt.instance]

    # --- queries ---------------------------------------------------------------------------------------
    def _encode_request(self, body: dict) -> tuple[bytes, str]:
        return codec.encode_payload(body, self.fmt)

    def _replies(self, name: str, body: dict | None, timeout_s: float | None,
                 raw: bool = False) -> Iterator[tuple[str | None, object]]:
        """Send one query with failover; yield (instance, reply object | ServiceError) as replies arrive
        (raw=True: ok replies as their bytes). Up to `attempts` gets, each to a live instance this query
        has not tried (then the shared key); fails over only while nothing has arrived yet."""
        timeout = self.timeout_s if timeout_s is None else timeout_s
        payload, encoding = self._encode_request(body) if body is not None else (None, None)
        self._wait_for_discovery()
        n = next(self._rr)
        tried_instances: set[str] = set()
        tried, timed_out, shared_tried = [], False, False
        for _ in range(self.attempts):
            chosen = self._next_target(name, tried_instances, shared_tried, n)
            if chosen is None:
                break
            target, instance = chosen
            tried.append(target)
            if instance is None:
                shared_tried = True
            else:
                tried_instances.add(instance)
            attempt = _Attempt(instance, set(tried_instances))
            self._track(attempt)
            t0 = time.monotonic()
            try:
                try:
                    replies = self.session.get(target, payload=payload, encoding=encoding, timeout=timeout,
                                               consolidation=zenoh.ConsolidationMode.NONE,
                                               cancellation_token=attempt.token)
                except zenoh.ZError:
                    if not attempt.token.is_cancelled:
                        raise
                    replies = ()        # cancelled before it was sent: its instance has left
                for reply in replies:
                    if reply.ok is not None:
                        if not self._count_reply(attempt):
                            break
                        data = reply.ok.payload.to_bytes()
                        yield instance, data if raw else codec.decode_reply(data, str(reply.ok.encoding))
                        continue
                    data = reply.err.payload.to_bytes()
                    if data == ZENOH_TIMEOUT_PAYLOAD:
                        timed_out = True
                        break
                    try:
                        err = service_error(codec.decode_reply(data, str(reply.err.encoding)), instance)
                    except ValueError:
                        raise ProtocolError(f"an error reply that is not JSON: {data[:200]!r}") from None
                    if (err.retryable and attempt.got == 0) or not self._count_reply(attempt):
                        break
                    yield instance, err
            finally:
                self._untrack(attempt)
            if attempt.got:
                return
            timed_out = timed_out or (not attempt.left and time.monotonic() - t0 >= timeout)
            self._mark_suspect(instance)
        if timed_out:
            raise ServiceTimeout(f"no answer to {name!r} within {timeout} s from {tried}")
        raise ServiceUnavailable(no_answer_message(key(self.prefix, name), f"tried {tried}; is atp-service up, with "
                                                   f"matching zenoh settings and prefix {self.prefix!r}?"))

    def _one(self, name: str, body: dict | None, timeout_s: float | None):
        for _, obj in self._replies(name, body, timeout_s):
            if isinstance(obj, ServiceError):
                raise obj
            return obj
        raise ProtocolError(f"the query {name!r} ended without a reply")

    # --- the API ---------------------------------------------------------------------------------------
    def plan(self, goal: Sequence[float], c: int | Sequence[float] = 0, z: Sequence[float] | None = None, *,
             model: str | None = None, version: int | None = None, project: bool = True,
             duration_s: float | None = None, timeout_s: float | None = None, **constraints) -> Plan:
        """One plan to goal (3,) m with discrete code c and continuous latent z (Z,).
        constraints: start (D,) rad, start_velocity (D,) rad/s (a moving start; needs start), start_phase
        (go on with the taught motion from that phase, [0, 0.98]; needs start), via_points [{index|phase,
        joints|position, tolerance}], joint_limits,
        hold_orientation, goal_orientation {quaternion [x, y, z, w] | rpy, tolerance_rad}, goal_axis {axis,
        direction, tolerance_rad}, goal_tolerance_m, obstacles [{shape, center, radius|half_extents|height, rpy, name}],
        clearance_m, scene (a name published on <prefix>/scene/<name>). Raises the ServiceError subclass of
        the wire error code."""
        body = plan_body(goal, c, z, model=model, version=version, project=project, duration_s=duration_s,
                         **constraints)
        return Plan.from_wire(self._one("plan", body, timeout_s))

    def plans(self, goal: Sequence[float] | None = None, c: int | Sequence[float] = 0,
              z: Sequence[float] | None = None, *, codes: str | Sequence[int] | None = None,
              z_channel: int | None = None, z_values: Sequence[float] | None = None,
              goals: Sequence[Sequence[float]] | None = None, skip_errors: bool = False,
              model: str | None = None, version: int | None = None, project: bool = True,
              duration_s: float | None = None, timeout_s: float | None = None, **constraints) -> Iterator[Plan]:
        """A stream of plans, one per (code, z value, goal): codes="all" or a list, a sweep of z channel
        z_channel over z_values, several goals. Yields plans as they arrive; a plan that failed raises its
        ServiceError (or is skipped with skip_errors=True)."""
        stream: dict = {}
        if codes is not None:
            stream["codes"] = codes if codes == "all" else [int(x) for x in codes]
        if z_channel is not None or z_values is not None:
            stream["z_sweep"] = {"channel": z_channel, "values": [float(v) for v in (z_values or [])]}
        if goals is not None:
            stream["goals"] = [[float(v) for v in g] for g in goals]
        body = plan_body(goal, c, z, model=model, version=version, project=project, duration_s=duration_s,
                         **constraints)
        if stream:
            body["stream"] = stream
        seen, count = 0, None
        for _, obj in self._replies("plan", body, timeout_s):
            if isinstance(obj, ServiceError):
                if obj.index is None:
                    raise obj       # the request as a whole was refused
                seen += 1
                if not skip_errors:
                    raise obj
            else:
                plan = Plan.from_wire(obj)
                count = plan.count
                seen += 1
                yield plan
            if count is not None and seen >= count:
                return
        if count is not None and seen < count:
            raise ServiceTimeout(f"the stream ended after {seen} of {count} plans")

    def encode(self, trajectory, *, model: str | None = None, version: int | None = None,
               timeout_s: float | None = None) -> Encoding:
        """The latent code of a trajectory: positions (T, D) rad (a Plan, an array or nested lists)."""
        positions = trajectory.positions if isinstance(trajectory, Plan) else trajectory
        rows = [[float(v) for v in row] for row in positions]
        body = {"positions": rows, **({"model": model} if model else {}), **({"version": version} if version else {})}
        return Encoding.from_wire(self._one("encode", body, timeout_s))

    def models(self, timeout_s: float | None = None) -> dict:
        """The models reply of one instance: {"instance", "models": [...with manifests], "refused": [...]}."""
        return self._one("models", None, timeout_s)

    def health(self, timeout_s: float | None = None) -> dict:
        return self._one("health", None, timeout_s)

    def robot_of(self, model: str | None = None, timeout_s: float | None = None) -> str:
        """The name of a loaded model's robot (default: the service's default model), from atp/models:
        the simulator or arm driver of that robot listens on atp/sim/<name>/."""
        models = self.models(timeout_s)["models"]
        for m in models:
            if (m["name"] == model) if model else m["default"]:
                return m.get("robot") or m["manifest"]["robot"]
        raise UnknownModel(f"no model {model!r} is loaded (models: {sorted({m['name'] for m in models})})",
                           field="model")

    def reachable(self, robot: str | None = "lwr4", keys: Sequence[str] | None = None,
                  wait_s: float = reach.REACH_WAIT_S) -> dict[str, bool]:
        """Which keys this session reaches: {key: True when a queryable answers it for this session}.
        Default keys: the service's plan, encode, models, health and, with a robot, its arm's state,
        stop, render, execute, reset. In a secured cell a key the router denies you reads False
        (docs/deploy.md); nothing is sent to the key itself."""
        if keys is None:
            keys = reach.service_keys(self.prefix) + (reach.sim_keys(self.prefix, robot) if robot else [])
        return reach.reachable(self.session, keys, wait_s)

    def model_detail(self, model: str | None = None, version: int | None = None,
                     timeout_s: float | None = None) -> dict:
        """What drawing a model version needs (`<prefix>/model`, wire.ModelDetailReply): its manifest,
        its robot's files (URDF, meshes) and its demonstrations with their hand paths."""
        body = {**({"model": model} if model else {}), **({"version": int(version)} if version else {})}
        return self._one("model", body, timeout_s)

    def scenes(self, name: str | None = None, timeout_s: float | None = None) -> list[dict]:
        """The scenes one instance holds (`<prefix>/scenes`, wire.SceneInfo each): name, version, source,
        model, obstacles (wire dicts), error; only those called name when given."""
        return self._one("scenes", {"name": name} if name else {}, timeout_s)["scenes"]

    def model_file(self, path: str, model: str | None = None, version: int | None = None,
                   timeout_s: float | None = None) -> bytes:
        """The bytes of one robot file listed in model_detail()["robot"]["files"]."""
        body = {"path": path, **({"model": model} if model else {}), **({"version": int(version)} if version else {})}
        for _, obj in self._replies("model/file", body, timeout_s, raw=True):
            if isinstance(obj, ServiceError):
                raise obj
            return obj
        raise ProtocolError("the query 'model/file' ended without a reply")

    # --- the simulated arm (atp_client.sim; `atp-sim up --robot ...` must be reachable) ----------------
    def execute(self, plan, robot: str | None = None, timeout_s: float | None = None, *, arm: str | None = None):
        """Execute a plan (or {"positions", "time_from_start"}) -> ExecutionReport: on the simulated arm
        `robot` (default: the robot of the plan's model), or on the arm `arm` (<prefix>/arm/<arm>/: a
        simulator or a ROS 2 arm, atp-ros2 up)."""
        from atp_client import sim  # sim imports nothing of Client's; imported late to keep the modules apart

        if robot is None and arm is None:
            robot = self.robot_of(plan.model if isinstance(plan, Plan) else None)
        return sim.execute(self.session, self.prefix, robot, plan, timeout_s, arm=arm)

    def follow(self, goal_key: str, *, arm: str | None = None, robot: str | None = None, c: int = 0,
               z: Sequence[float] | None = None, model: str | None = None, lead_s: float | None = None,
               min_interval_s: float | None = None, duration_s: float | None = None, phase: bool = True, on_event=None,
               **plan_options):
        """Follow the goals put on goal_key with the arm `arm` (or the simulated `robot`): each new goal
        (latest wins, one plan in flight) is planned from the arm's reference state lead_s ahead and takes
        over then, going on with the taught motion from its phase there (phase=False: a whole motion each time)
        (atp_client.follow). -> a started Follower; stop() it (or use it as a context manager)."""
        from atp_client import follow

        return follow.Follower(self, goal_key, arm=arm, robot=robot, c=c, z=z, model=model,
                               lead_s=follow.DEFAULT_LEAD_S if lead_s is None else lead_s,
                               min_interval_s=follow.DEFAULT_MIN_INTERVAL_S if min_interval_s is None else min_interval_s,
                               duration_s=duration_s, phase=phase, on_event=on_event, plan_options=plan_options).start()

    def plan_and_execute(self, goal: Sequence[float], c: int | Sequence[float] = 0, z: Sequence[float] | None = None,
                         *, robot: str | None = None, arm: str | None = None, timeout_s: float | None = None,
                         **plan_options):
        """Plan from the arm's current joints (the start constraint) and execute -> (Plan, ExecutionReport).
        robot: the simulated arm's name (default: the robot of the model planned with); arm: an arm's name
        instead (<prefix>/arm/<arm>/)."""
        from atp_client import sim

        if robot is None and arm is None:
            robot = self.robot_of(plan_options.get("model"))
        return sim.plan_and_execute(self, goal, c, z, robot=robot, arm=arm, timeout=timeout_s, **plan_options)


def plan_body(goal, c=0, z=None, *, model=None, version=None, project=True, duration_s=None, scene=None,
              **constraints) -> dict:
    """The wire request object (wire.PlanQuery's fields) of a plan call."""
    known = {"start", "via_points", "joint_limits", "hold_orientation", "goal_tolerance_m", "obstacles", "clearance_m",
             "goal_orientation", "goal_axis", "start_velocity", "start_phase"}
    unknown = set(constraints) - known
    if unknown:
        raise TypeError(f"unknown constraint(s) {sorted(unknown)}; known: {sorted(known)}")
    body: dict = {}
    if goal is not None:
        body["goal"] = [float(v) for v in goal]
    body["c"] = int(c) if not isinstance(c, (list, tuple)) and not hasattr(c, "tolist") else [float(v) for v in c]
    if z is not None:
        body["z"] = [float(v) for v in z]
    if model is not None:
        body["model"] = model
    if version is not None:
        body["version"] = int(version)
    if not project:
        body["project"] = False
    if duration_s is not None:
        body["duration_s"] = float(duration_s)
    if scene is not None:
        body["scene"] = str(scene)
    cons = {}
    for k, v in constraints.items():
        if k in ("start", "start_velocity") and v is not None:
            cons[k] = [float(x) for x in v]
        elif k == "via_points" and v is not None:
            cons[k] = [_via_dict(p) for p in v]
        elif k == "obstacles" and v is not None:
            cons[k] = [_plain_obstacle(o) for o in v]
        elif k in ("goal_orientation", "goal_axis") and v is not None:
            cons[k] = _plain_obstacle(v)          # {"quaternion" | "rpy", "tolerance_rad"}, {"axis", "direction", ...}
        elif k == "start_phase" and v is not None:
            cons[k] = float(v)
        elif v is not None:
            cons[k] = v
    if cons:
        body["constraints"] = cons
    return body


def _plain_obstacle(o) -> dict:
    """An obstacle dict (numpy arrays and tuples as lists, numbers as floats)."""
    out = {}
    for k, v in dict(o).items():
        if hasattr(v, "tolist"):
            v = v.tolist()
        if isinstance(v, (list, tuple)):
            v = [float(x) for x in v]
        out[k] = v
    return out


def _via_dict(p) -> dict:
    d = p.model_dump(exclude_none=True) if hasattr(p, "model_dump") else dict(p)
    for k in ("joints", "position"):
        if k in d and d[k] is not None:
            d[k] = [float(v) for v in d[k]]
    return d

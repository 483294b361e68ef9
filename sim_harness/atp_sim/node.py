"""The simulated arm on Zenoh: the thin adapter between the wire and the Controller.

Keys, under `<prefix>/sim/<robot>/`:
- `execute`  query: a trajectory (JSON or msgpack) -> its execution report (JSON) when the motion ends,
             or `reply_err` {"code", "message", "field"} and the arm does not move.
- `state`    published at the state rate (JSON); also a queryable answering the latest state.
- `stop`     query: halt a running motion -> {"stopped": bool, "positions": [D]}.
- `reset`    query: optional {"positions": [D]} (default home) -> {"positions": [D]}.
- `render`   query: {"plan": trajectory, "executed": report (optional), "title": str} -> PNG bytes.
- `scene`    query: {"obstacles": [...], "exclude": [names]} -> {"bodies": [...], "excluded": [...]}: the
             scene's collision bodies (the paper's objects stay; no payload: read them); also taken from puts on
             `<prefix>/scene/<name>` with `atp-sim up --scene NAME`.
Liveliness token `<prefix>/alive/sim/<robot>` while up.

The arm's keys, as every atp arm answers them (the ROS 2 bridge too): `<prefix>/arm/<robot>/execute`,
`state` (queryable and published) and `stop`, the same handlers and payloads; token
`<prefix>/alive/arm/<robot>`.

Every query is answered on its own thread, so state and stop answer while an execution runs.
"""

from __future__ import annotations

import json
import logging
import threading
from typing import Callable

import numpy as np
import zenoh

from atp.errors import AtpError, InvalidArgumentError
from atp_sim.controller import Controller
from atp_sim.trajectory import decode_payload

log = logging.getLogger("atp_sim")

JSON = "application/json"
EXECUTE_WAIT_MARGIN_S = 60.0     # wait for the motion's end this long past its duration and settle


ARM_LEAVES = ("execute", "state", "stop")     # the keys every atp arm answers (docs/sim.md)


def sim_key(prefix: str, robot: str, leaf: str) -> str:
    return f"{prefix}/sim/{robot}/{leaf}"


def arm_key(prefix: str, robot: str, leaf: str) -> str:
    return f"{prefix}/arm/{robot}/{leaf}"


def _names(value) -> list[str]:
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise InvalidArgumentError("exclude must be a list of body names", field="exclude")
    return value


def scene_document(data: bytes):
    """A scene put or file: a JSON object or a bare JSON list (msgpack maps too)."""
    if data.lstrip()[:1] == b"[":
        try:
            return json.loads(data)
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise InvalidArgumentError(f"scene is not valid JSON: {e}", field="payload") from None
    return decode_payload(data)


def scene_obstacles(doc) -> list:
    """The obstacles of a scene document ({"obstacles": [...]} or a bare list), validated against the
    wire's SceneMessage -> atp.plan.obstacles.Obstacle list. Raises InvalidArgumentError naming the field."""
    from pydantic import ValidationError

    from atp.plan.obstacles import obstacle_from_dict
    from atp_client import codec
    from atp_client.wire import SceneMessage

    if isinstance(doc, list):
        doc = {"obstacles": doc}
    try:
        msg = SceneMessage.model_validate({"obstacles": doc.get("obstacles", [])})
    except ValidationError as e:
        err = codec.validation_error(e)
        raise InvalidArgumentError(err.message, field=err.field) from None
    return [obstacle_from_dict(o.model_dump(exclude_none=True), f"obstacles.{i}") for i, o in enumerate(msg.obstacles)]


def _payload(query: zenoh.Query) -> bytes:
    return query.payload.to_bytes() if query.payload is not None else b""


class SimNode:
    """Declares the simulator's keys on an open session; undeclared by close()."""

    def __init__(self, session: zenoh.Session, controller: Controller, prefix: str = "atp",
                 scene: str | None = None):
        self.session = session
        self.controller = controller
        robot = controller.robot.name
        self.keys = {leaf: sim_key(prefix, robot, leaf)
                     for leaf in ("execute", "state", "stop", "reset", "render", "scene")}
        self.arm_keys = {leaf: arm_key(prefix, robot, leaf) for leaf in ARM_LEAVES}
        self._publisher = session.declare_publisher(self.keys["state"], encoding=JSON)
        self._arm_publisher = session.declare_publisher(self.arm_keys["state"], encoding=JSON)
        handlers: dict[str, Callable[[zenoh.Query], tuple[bytes, str]]] = {
            "execute": self._execute, "state": self._state, "stop": self._stop, "reset": self._reset,
            "render": self._render, "scene": self._scene,
        }
        dispatch = {leaf: (self._execute_dispatcher() if leaf == "execute" else self._dispatcher(fn))
                    for leaf, fn in handlers.items()}
        self._queryables = [session.declare_queryable(self.keys[leaf], dispatch[leaf]) for leaf in handlers]
        self._queryables += [session.declare_queryable(self.arm_keys[leaf], dispatch[leaf]) for leaf in ARM_LEAVES]
        self._token = session.liveliness().declare_token(f"{prefix}/alive/sim/{robot}")
        self._arm_token = session.liveliness().declare_token(f"{prefix}/alive/arm/{robot}")
        self._scene_sub = (session.declare_subscriber(f"{prefix}/scene/{scene}", self._on_scene_put)
                           if scene else None)

    def publish_state(self, state: dict) -> None:
        """Called from the physics thread at the state rate."""
        try:
            doc = json.dumps(state)
            self._publisher.put(doc)
            self._arm_publisher.put(doc)
        except zenoh.ZError as e:
            log.warning("state publication failed: %s", e)

    def _on_scene_put(self, sample: zenoh.Sample) -> None:
        try:
            obstacles = scene_obstacles(scene_document(sample.payload.to_bytes()))
            self.controller.set_scene(obstacles)
            log.info("scene from %s: %d obstacles", sample.key_expr, len(obstacles))
        except AtpError as e:
            log.warning("scene put on %s refused: %s", sample.key_expr, e.message)

    def close(self) -> None:
        if self._scene_sub is not None:
            self._scene_sub.undeclare()
        self._token.undeclare()
        self._arm_token.undeclare()
        for q in self._queryables:
            q.undeclare()
        self._publisher.undeclare()
        self._arm_publisher.undeclare()

    # --- query handling ---------------------------------------------------------------------------
    def _dispatcher(self, fn):
        def on_query(query: zenoh.Query) -> None:
            threading.Thread(target=self._answer, args=(fn, query), daemon=True).start()
        return on_query

    def _execute_dispatcher(self):
        """execute: the trajectory is checked and queued in the order the queries arrive (a replacement
        planned from the one sent before it must find it queued), then waited for on a thread of its own."""
        def on_query(query: zenoh.Query) -> None:
            try:
                motion = self.controller.submit(decode_payload(_payload(query)))
            except (AtpError, ValueError, TypeError, KeyError) as e:
                error = e

                def refuse(_q):
                    raise error
                threading.Thread(target=self._answer, args=(refuse, query), daemon=True).start()
                return
            threading.Thread(target=self._answer, args=(lambda q: self._report(motion), query), daemon=True).start()
        return on_query

    @staticmethod
    def _answer(fn, query: zenoh.Query) -> None:
        with query:
            try:
                body, encoding = fn(query)
            except AtpError as e:
                body, encoding, ok = json.dumps(e.to_dict()), JSON, False
            except (ValueError, TypeError, KeyError) as e:
                log.exception("query on %s failed", query.key_expr)
                body, encoding, ok = json.dumps({"code": "internal", "message": f"{type(e).__name__}: {e}",
                                                 "field": None}), JSON, False
            else:
                ok = True
            try:
                if ok:
                    query.reply(query.key_expr, body, encoding=encoding)
                else:
                    query.reply_err(body, encoding=encoding)
            except zenoh.ZError as e:  # the querier is gone (timed out, closed): nobody to tell
                log.warning("reply on %s not delivered: %s", query.key_expr, e)

    def _execute(self, query: zenoh.Query) -> tuple[bytes, str]:
        return self._report(self.controller.submit(decode_payload(_payload(query))))

    def _report(self, motion) -> tuple[bytes, str]:
        """Wait for a queued motion's end (or its replacement) -> its execution report."""
        timeout = motion.ref.duration_s + self.controller.cfg.settle_s + EXECUTE_WAIT_MARGIN_S
        return json.dumps(self.controller.wait(motion, timeout)).encode(), JSON

    def _state(self, query: zenoh.Query) -> tuple[bytes, str]:
        """The latest state; with `at=<unix s>` (selector), the reference state at that time instead (what a
        plan that takes over then starts from: Controller.reference_at)."""
        at = dict(query.parameters).get("at")
        if at is None:
            return json.dumps(self.controller.state()).encode(), JSON
        try:
            unix_s = float(at)
        except ValueError:
            raise InvalidArgumentError(f"at must be a unix time in seconds, got {at!r}", field="at") from None
        if not np.isfinite(unix_s):
            raise InvalidArgumentError("at must be finite", field="at")
        return json.dumps(self.controller.reference_at(unix_s)).encode(), JSON

    def _stop(self, query: zenoh.Query) -> tuple[bytes, str]:
        return json.dumps(self.controller.stop()).encode(), JSON

    def _reset(self, query: zenoh.Query) -> tuple[bytes, str]:
        raw = _payload(query)
        doc = decode_payload(raw) if raw.strip() else {}
        unknown = sorted(set(doc) - {"positions", "obstacles", "exclude"})
        if unknown:
            raise InvalidArgumentError(f"reset takes positions, obstacles, exclude; not {unknown}", field=unknown[0])
        out = {}
        if "obstacles" in doc or "exclude" in doc:
            out.update(self.controller.set_scene(scene_obstacles(doc), _names(doc.get("exclude", []))))
        out.update(self.controller.reset(doc.get("positions")))
        return json.dumps(out).encode(), JSON

    def _scene(self, query: zenoh.Query) -> tuple[bytes, str]:
        raw = _payload(query)
        if not raw.strip():      # no payload: what the scene holds now
            return json.dumps(self.controller.scene_state()).encode(), JSON
        doc = decode_payload(raw)
        unknown = sorted(set(doc) - {"obstacles", "exclude"})
        if unknown:
            raise InvalidArgumentError(f"scene takes obstacles, exclude; not {unknown}", field=unknown[0])
        return json.dumps(self.controller.set_scene(scene_obstacles(doc), _names(doc.get("exclude", [])))).encode(), JSON

    def _render(self, query: zenoh.Query) -> tuple[bytes, str]:
        from atp_sim.render import render_png_from_docs

        doc = decode_payload(_payload(query))
        if not isinstance(doc.get("plan"), dict):
            raise InvalidArgumentError("render needs {'plan': trajectory, 'executed': report (optional)}", field="plan")
        extra = scene_obstacles(doc) if "obstacles" in doc else []
        png = render_png_from_docs(self.controller.robot, doc["plan"], doc.get("executed"), doc.get("title"),
                                   obstacles=list(self.controller.scene_obstacles) + extra)
        return png, "image/png"

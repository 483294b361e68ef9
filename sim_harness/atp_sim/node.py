"""The simulated arm on Zenoh: the thin adapter between the wire and the Controller.

Keys, under `<prefix>/sim/<robot>/`:
- `execute`  query: a trajectory (JSON or msgpack) -> its execution report (JSON) when the motion ends,
             or `reply_err` {"code", "message", "field"} and the arm does not move.
- `state`    published at the state rate (JSON); also a queryable answering the latest state.
- `stop`     query: halt a running motion -> {"stopped": bool, "positions": [D]}.
- `reset`    query: optional {"positions": [D]} (default home) -> {"positions": [D]}.
- `render`   query: {"plan": trajectory, "executed": report (optional), "title": str} -> PNG bytes.
Liveliness token `<prefix>/alive/sim/<robot>` while up.

Every query is answered on its own thread, so state and stop answer while an execution runs.
"""

from __future__ import annotations

import json
import logging
import threading
from typing import Callable

import zenoh

from atp.errors import AtpError, InvalidArgumentError
from atp_sim.controller import Controller
from atp_sim.trajectory import decode_payload

log = logging.getLogger("atp_sim")

JSON = "application/json"
EXECUTE_WAIT_MARGIN_S = 60.0     # wait for the motion's end this long past its duration and settle


def sim_key(prefix: str, robot: str, leaf: str) -> str:
    return f"{prefix}/sim/{robot}/{leaf}"


def _payload(query: zenoh.Query) -> bytes:
    return query.payload.to_bytes() if query.payload is not None else b""


class SimNode:
    """Declares the simulator's keys on an open session; undeclared by close()."""

    def __init__(self, session: zenoh.Session, controller: Controller, prefix: str = "atp"):
        self.session = session
        self.controller = controller
        robot = controller.robot.name
        self.keys = {leaf: sim_key(prefix, robot, leaf) for leaf in ("execute", "state", "stop", "reset", "render")}
        self._publisher = session.declare_publisher(self.keys["state"], encoding=JSON)
        handlers: dict[str, Callable[[zenoh.Query], tuple[bytes, str]]] = {
            "execute": self._execute, "state": self._state, "stop": self._stop, "reset": self._reset,
            "render": self._render,
        }
        self._queryables = [session.declare_queryable(self.keys[leaf], self._dispatcher(fn))
                            for leaf, fn in handlers.items()]
        self._token = session.liveliness().declare_token(f"{prefix}/alive/sim/{robot}")

    def publish_state(self, state: dict) -> None:
        """Called from the physics thread at the state rate."""
        try:
            self._publisher.put(json.dumps(state))
        except zenoh.ZError as e:
            log.warning("state publication failed: %s", e)

    def close(self) -> None:
        self._token.undeclare()
        for q in self._queryables:
            q.undeclare()
        self._publisher.undeclare()

    # --- query handling ---------------------------------------------------------------------------
    def _dispatcher(self, fn):
        def on_query(query: zenoh.Query) -> None:
            threading.Thread(target=self._answer, args=(fn, query), daemon=True).start()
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
        motion = self.controller.submit(decode_payload(_payload(query)))
        timeout = motion.ref.duration_s + self.controller.cfg.settle_s + EXECUTE_WAIT_MARGIN_S
        return json.dumps(self.controller.wait(motion, timeout)).encode(), JSON

    def _state(self, query: zenoh.Query) -> tuple[bytes, str]:
        return json.dumps(self.controller.state()).encode(), JSON

    def _stop(self, query: zenoh.Query) -> tuple[bytes, str]:
        return json.dumps(self.controller.stop()).encode(), JSON

    def _reset(self, query: zenoh.Query) -> tuple[bytes, str]:
        raw = _payload(query)
        positions = decode_payload(raw).get("positions") if raw.strip() else None
        return json.dumps(self.controller.reset(positions)).encode(), JSON

    def _render(self, query: zenoh.Query) -> tuple[bytes, str]:
        from atp_sim.render import render_png_from_docs

        doc = decode_payload(_payload(query))
        if not isinstance(doc.get("plan"), dict):
            raise InvalidArgumentError("render needs {'plan': trajectory, 'executed': report (optional)}", field="plan")
        png = render_png_from_docs(self.controller.robot, doc["plan"], doc.get("executed"), doc.get("title"))
        return png, "image/png"

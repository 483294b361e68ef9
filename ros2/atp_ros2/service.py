"""The atp side of a ROS 2 arm: `<prefix>/arm/<name>/{execute,state,stop}` with the simulator's payloads
(docs/sim.md), the state also put on `<prefix>/arm/<name>/state` as joint states arrive (at most
STATE_PUBLISH_MAX_HZ), and the liveliness token `<prefix>/alive/arm/<name>`.

Every query is answered on its own thread, so state and stop answer while an execute waits.
"""

from __future__ import annotations

import json
import logging
import threading

import zenoh

from atp.errors import AtpError
from atp_ros2.arm import Ros2Arm
from atp_sim.trajectory import decode_payload

log = logging.getLogger("atp_ros2")
JSON = "application/json"
ARM_LEAVES = ("execute", "state", "stop")


def arm_key(prefix: str, name: str, leaf: str) -> str:
    return f"{prefix}/arm/{name}/{leaf}"


def _payload(query: zenoh.Query) -> bytes:
    return query.payload.to_bytes() if query.payload is not None else b""


class ArmService:
    """Declares the arm's keys on an open session; undeclared by close()."""

    def __init__(self, session: zenoh.Session, arm: Ros2Arm, prefix: str = "atp"):
        self.arm, name = arm, arm.cfg.name
        self.keys = {leaf: arm_key(prefix, name, leaf) for leaf in ARM_LEAVES}
        self._publisher = session.declare_publisher(self.keys["state"], encoding=JSON)
        handlers = {"execute": lambda q: self.arm.execute(decode_payload(_payload(q))),
                    "state": lambda q: self.arm.state(), "stop": lambda q: self.arm.stop()}
        self._queryables = [session.declare_queryable(self.keys[leaf], self._dispatcher(fn))
                            for leaf, fn in handlers.items()]
        self._token = session.liveliness().declare_token(f"{prefix}/alive/arm/{name}")

    def publish_state(self, state: dict) -> None:
        try:
            self._publisher.put(json.dumps(state))
        except zenoh.ZError as e:
            log.warning("state publication failed: %s", e)

    def close(self) -> None:
        self._token.undeclare()
        for q in self._queryables:
            q.undeclare()
        self._publisher.undeclare()

    def _dispatcher(self, fn):
        def on_query(query: zenoh.Query) -> None:
            threading.Thread(target=self._answer, args=(fn, query), daemon=True).start()
        return on_query

    @staticmethod
    def _answer(fn, query: zenoh.Query) -> None:
        with query:
            try:
                body, ok = json.dumps(fn(query)), True
            except AtpError as e:
                body, ok = json.dumps(e.to_dict()), False
            except (ValueError, TypeError, KeyError) as e:
                log.exception("query on %s failed", query.key_expr)
                body, ok = json.dumps({"code": "internal", "message": f"{type(e).__name__}: {e}", "field": None}), False
            try:
                if ok:
                    query.reply(query.key_expr, body, encoding=JSON)
                else:
                    query.reply_err(body, encoding=JSON)
            except zenoh.ZError as e:      # the querier is gone (timed out, closed): nobody to tell
                log.warning("reply on %s not delivered: %s", query.key_expr, e)

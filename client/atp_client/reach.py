"""Which keys a session reaches, without sending anything to them: a zenoh querier's matching status
says whether some queryable answers its key for this session. Behind a secured router it is False for
a key access control denies to this user (the router does not announce that queryable to it) as well
as for a key nobody serves (docs/deploy.md)."""

from __future__ import annotations

import time
from collections.abc import Sequence

import zenoh

from atp_client.wire import key

REACH_WAIT_S = 1.0            # how long declarations may take to arrive (loopback: milliseconds; sites: more)
POLL_S = 0.02
SERVICE_ENDPOINTS = ("plan", "encode", "models", "health")
SIM_ENDPOINTS = ("state", "stop", "render", "execute", "reset")


def service_keys(prefix: str) -> list[str]:
    return [key(prefix, name) for name in SERVICE_ENDPOINTS]


def sim_keys(prefix: str, robot: str) -> list[str]:
    return [f"{prefix}/sim/{robot}/{leaf}" for leaf in SIM_ENDPOINTS]


def reachable(session: zenoh.Session, keys: Sequence[str], wait_s: float = REACH_WAIT_S) -> dict[str, bool]:
    """{key: a queryable answers it for this session}; waits up to wait_s for every key to match (a key
    that stays False costs the whole wait)."""
    queriers = {k: session.declare_querier(k) for k in keys}
    try:
        deadline = time.monotonic() + wait_s
        while True:
            status = {k: q.matching_status.matching for k, q in queriers.items()}
            if all(status.values()) or time.monotonic() >= deadline:
                return status
            time.sleep(POLL_S)
    finally:
        for q in queriers.values():
            q.undeclare()

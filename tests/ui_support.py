"""Helpers for the page tests (no tests here): the tuning page in this process, on a real viser server,
as a client of the given zenoh endpoints."""

from __future__ import annotations

import time
from contextlib import contextmanager

from atp_client import Client
from atp_client.zconfig import ZenohSettings, free_loopback_port


def wait(pred, timeout_s: float, poll_s: float = 0.01):
    end = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > end:
            raise TimeoutError("condition not met")
        time.sleep(poll_s)


@contextmanager
def running_page(*endpoints: str, first_plan_timeout_s: float | None = 60.0, **client_kw):
    """A TuningPage connected to endpoints (loopback, no scouting); waits for its first plan unless
    first_plan_timeout_s is None. Closes the page, the viser server and the client on exit."""
    import viser
    from atp_ui.config import UiConfig
    from atp_ui.page import TuningPage

    settings = ZenohSettings(mode="peer", connect=tuple(endpoints), multicast_scouting=False)
    plan_timeout_s = client_kw.pop("plan_timeout_s", UiConfig().plan_timeout_s)
    with Client(settings=settings, attempts=1, **client_kw) as client:
        server = viser.ViserServer(host="127.0.0.1", port=free_loopback_port(), verbose=False)
        page = TuningPage(server, client, UiConfig(plan_timeout_s=plan_timeout_s))
        try:
            if first_plan_timeout_s is not None:
                wait(lambda: page.plan is not None, first_plan_timeout_s)
            yield page
        finally:
            page.close()
            server.stop()

"""Latest wins: run the newest submitted request, drop the ones it overtook, never let an older result
overwrite a newer one.

One request is in flight at a time (a plan takes a few ms; a slider sends at most 20 changes a second).
A request submitted while one runs waits in a single slot, replacing whatever waited there, so after a
drag only the last position is planned. Each request carries a sequence number; a result is delivered
only when its number is above the last one delivered.
"""

from __future__ import annotations

import logging
import threading
from typing import Callable, Generic, TypeVar

log = logging.getLogger("atp_ui.latest")

Req = TypeVar("Req")
Res = TypeVar("Res")


class LatestWins(Generic[Req, Res]):
    """run(request) -> result runs on the worker thread; deliver(seq, request, result_or_exception) is
    called on the same thread, in increasing seq order, for the requests that ran."""

    def __init__(self, run: Callable[[Req], Res], deliver: Callable[[int, Req, "Res | Exception"], None],
                 name: str = "atp-ui-latest"):
        self._run, self._deliver = run, deliver
        self._cond = threading.Condition()
        self._waiting: tuple[int, Req] | None = None
        self._seq = 0
        self._delivered = 0
        self._closed = False
        self.dropped = 0                    # requests replaced before they ran
        self._thread = threading.Thread(target=self._loop, name=name, daemon=True)
        self._thread.start()

    def submit(self, request: Req) -> int:
        """Queue request as the newest; returns its sequence number."""
        with self._cond:
            if self._closed:
                raise RuntimeError("LatestWins is closed")
            self._seq += 1
            if self._waiting is not None:
                self.dropped += 1
            self._waiting = (self._seq, request)
            self._cond.notify()
            return self._seq

    @property
    def last_submitted(self) -> int:
        with self._cond:
            return self._seq

    @property
    def last_delivered(self) -> int:
        with self._cond:
            return self._delivered

    def _loop(self) -> None:
        while True:
            with self._cond:
                while self._waiting is None and not self._closed:
                    self._cond.wait()
                if self._closed:
                    return
                seq, request = self._waiting
                self._waiting = None
            try:
                result = self._run(request)
            except Exception as e:  # noqa: BLE001 - handed to deliver, which shows it on the page
                result = e
            with self._cond:
                if seq <= self._delivered:
                    continue
                self._delivered = seq
            try:
                self._deliver(seq, request, result)
            except Exception:  # noqa: BLE001 - a drawing bug must not stop planning; logged with traceback
                log.exception("delivering result %d failed", seq)

    def close(self, timeout_s: float = 5.0) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        self._thread.join(timeout_s)

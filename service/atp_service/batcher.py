"""Batching: one worker thread turns whatever plan requests are queued into one plan_batch call per model.

A job is one query: one plan or a stream of many. The worker takes up to `max_batch` plans from the front
of the queue (a long stream is split over several calls, so its first replies leave early, and the rest
of it goes to the back of the queue so that it does not hold up the queries behind it), optionally
waiting `window_s` for more to arrive, plans them, and hands each result to the job's sink as soon as its
batch is done. No zenoh here: the sink is whatever the server passes in.
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from dataclasses import dataclass, field
from typing import Protocol

from atp.errors import AtpError
from atp.plan.planner import PlanRequest, PlanResult

from atp_service.registry import Entry

log = logging.getLogger("atp_service.batcher")

DEFAULT_MAX_BATCH = 64


class Sink(Protocol):
    def result(self, index: int, result: PlanResult, timing_ms: dict) -> None: ...
    def error(self, index: int, error: AtpError) -> None: ...
    def done(self) -> None: ...


class ServiceStopping(AtpError):
    code = "internal"


@dataclass
class Job:
    entry: Entry
    requests: list[PlanRequest]
    sink: Sink
    received_s: float = field(default_factory=time.perf_counter)
    next_index: int = 0          # first request not yet taken by the worker
    finished: int = 0            # requests answered

    @property
    def count(self) -> int:
        return len(self.requests)


class Batcher:
    def __init__(self, max_batch: int = DEFAULT_MAX_BATCH, window_s: float = 0.0, name: str = "atp-batcher"):
        if max_batch < 1:
            raise ValueError("max_batch must be >= 1")
        if window_s < 0:
            raise ValueError("window_s must be >= 0")
        self.max_batch = max_batch
        self.window_s = window_s
        self._queue: collections.deque[Job] = collections.deque()
        self._cond = threading.Condition()
        self._accepting = True
        self._stop = False
        self._queued_plans = 0
        self.plans_done = 0
        self.batches_done = 0
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    @property
    def queued_plans(self) -> int:
        return self._queued_plans

    def submit(self, job: Job) -> None:
        with self._cond:
            if not self._accepting:
                raise ServiceStopping("the service is shutting down")
            self._queue.append(job)
            self._queued_plans += job.count
            self._cond.notify()

    def close(self, drain_timeout_s: float = 5.0) -> None:
        """Refuse new jobs, answer the queued ones within drain_timeout_s, refuse what is left."""
        with self._cond:
            self._accepting = False
            self._cond.notify_all()
        deadline = time.monotonic() + drain_timeout_s
        while time.monotonic() < deadline:
            with self._cond:
                if not self._queue:
                    break
            time.sleep(0.005)
        with self._cond:
            self._stop = True
            left = list(self._queue)
            self._queue.clear()
            self._cond.notify_all()
        self._thread.join(timeout=drain_timeout_s + 5)
        for job in left:
            err = ServiceStopping("the service shut down before planning this request")
            for i in range(job.next_index, job.count):
                job.sink.error(i, err)
            job.sink.done()

    # --- the worker ------------------------------------------------------------------------------------
    def _take(self) -> list[tuple[Job, int]]:
        """(job, request index) pairs for one round, at most max_batch, front of the queue first."""
        with self._cond:
            while not self._queue and not self._stop:
                self._cond.wait()
            if self._stop:
                return []
            if self.window_s > 0 and self._queued_plans < self.max_batch:
                end = self._queue[0].received_s + self.window_s
                while (self._queued_plans < self.max_batch and self._accepting
                       and (left := end - time.perf_counter()) > 0):
                    self._cond.wait(left)
            taken = []
            while self._queue and len(taken) < self.max_batch:
                job = self._queue.popleft()
                n = min(job.count - job.next_index, self.max_batch - len(taken))
                taken += [(job, i) for i in range(job.next_index, job.next_index + n)]
                job.next_index += n
                if job.next_index < job.count:
                    self._queue.append(job)     # the rest of a long stream waits behind the others
            self._queued_plans -= len(taken)
            return taken

    def _run(self) -> None:
        while True:
            taken = self._take()
            if not taken:
                return
            by_model: dict[int, list[tuple[Job, int]]] = {}
            for job, i in taken:
                by_model.setdefault(id(job.entry), []).append((job, i))
            for items in by_model.values():
                self._plan(items, batch_size=len(taken))
            self.batches_done += 1

    def _plan(self, items: list[tuple[Job, int]], batch_size: int) -> None:
        planner = items[0][0].entry.planner
        reqs = [job.requests[i] for job, i in items]
        t0 = time.perf_counter()
        results = self._plan_isolated(planner, reqs)
        t1 = time.perf_counter()
        for (job, i), res in zip(items, results):
            if isinstance(res, AtpError):
                job.sink.error(i, res)
            else:
                job.sink.result(i, res, {"queue": (t0 - job.received_s) * 1000, "batch": (t1 - t0) * 1000,
                                         "batch_size": float(batch_size)})
            job.finished += 1
            if job.finished == job.count:
                job.sink.done()
        self.plans_done += len(items)

    @staticmethod
    def _plan_isolated(planner, reqs: list[PlanRequest]) -> list:
        """plan_batch, and if the batch as a whole fails unexpectedly, each request alone so that one bad
        request cannot fail its neighbours; one that still fails becomes an internal error."""
        try:
            return planner.plan_batch(reqs)
        except AtpError as e:
            return [e] * len(reqs) if len(reqs) == 1 else Batcher._one_by_one(planner, reqs)
        except Exception:  # a planner bug must not kill the worker: logged, isolated, answered
            log.exception("plan_batch failed for a batch of %d; planning them one by one", len(reqs))
            return Batcher._one_by_one(planner, reqs)

    @staticmethod
    def _one_by_one(planner, reqs: list[PlanRequest]) -> list:
        out = []
        for r in reqs:
            try:
                out.append(planner.plan_batch([r])[0])
            except AtpError as e:
                out.append(e)
            except Exception as e:  # noqa: BLE001 - reported to the caller as `internal`, with the log
                log.exception("plan failed")
                out.append(AtpError(f"internal planner error: {type(e).__name__}: {e}"))
        return out

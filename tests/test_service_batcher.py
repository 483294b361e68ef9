"""The batcher with the real planner and model, without zenoh: queued requests planned in one
plan_batch call, long streams split and rotated behind the others, every request answered exactly
once, item errors isolated, shutdown draining and then refusing what is left."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from atp.errors import UnreachableGoalError
from atp.plan.planner import PlanRequest
from atp_service.batcher import Batcher, Job, ServiceStopping
from atp_service.registry import ModelRegistry

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def entry():
    registry = ModelRegistry(ROOT / "model_store")
    registry.scan()
    return registry.resolve(None)


@dataclass
class Sink:
    """Records what the batcher hands back; `order` is shared to see which job finished first."""

    order: list = field(default_factory=list)
    name: str = ""
    results: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)
    errors: dict = field(default_factory=dict)
    finished: threading.Event = field(default_factory=threading.Event)
    done_calls: int = 0

    def result(self, index, result, timing_ms):
        assert index not in self.results and index not in self.errors
        self.results[index] = result
        self.timings[index] = timing_ms

    def error(self, index, error):
        assert index not in self.results and index not in self.errors
        self.errors[index] = error

    def done(self):
        self.done_calls += 1
        self.order.append(self.name)
        self.finished.set()


def req(x: float = 0.0, c: int = 0) -> PlanRequest:
    return PlanRequest(goal=(x, -0.7, 0.2), c=c)


def test_queued_requests_share_a_batch_and_long_streams_rotate(entry):
    b = Batcher(max_batch=8, window_s=0.3)     # the window holds the first round until all are queued
    order: list = []
    first, stream = Sink(order, "first"), Sink(order, "stream")
    singles = [Sink(order, f"single{i}") for i in range(3)]
    try:
        b.submit(Job(entry=entry, requests=[req()], sink=first))
        b.submit(Job(entry=entry, requests=[req(0.005 * i, c=i % 4) for i in range(20)], sink=stream))
        for s in singles:
            b.submit(Job(entry=entry, requests=[req(0.1)], sink=s))
        for s in [first, stream, *singles]:
            assert s.finished.wait(30)
    finally:
        b.close()
    # rounds of 8: first + 7 of the stream | the 3 singles + 5 | the last 8 of the stream
    assert first.timings[0]["batch_size"] == 8 and all(s.timings[0]["batch_size"] == 8 for s in singles)
    assert order.index("stream") == len(order) - 1        # the singles did not wait for the whole stream
    assert sorted(stream.results) == list(range(20)) and stream.done_calls == 1 and not stream.errors
    for i, r in stream.results.items():                  # each result is its own request's
        assert r.c == i % 4 and r.goal_error_m < 1e-3
    assert b.batches_done == 3 and b.plans_done == 24


def test_item_errors_do_not_touch_their_neighbours(entry):
    b = Batcher(max_batch=8, window_s=0.2)
    good, bad = Sink(name="good"), Sink(name="bad")
    try:
        b.submit(Job(entry=entry, requests=[req(0.05)], sink=good))
        b.submit(Job(entry=entry, requests=[PlanRequest(goal=(3.0, 3.0, 3.0), c=0)], sink=bad))
        assert good.finished.wait(30) and bad.finished.wait(30)
    finally:
        b.close()
    assert good.results[0].converged and good.timings[0]["batch_size"] == 2
    assert isinstance(bad.errors[0], UnreachableGoalError)


def test_close_drains_then_refuses_what_is_left(entry):
    b = Batcher(max_batch=1)
    long = Sink(name="long")
    b.submit(Job(entry=entry, requests=[req(0.001 * i) for i in range(256)], sink=long))
    time.sleep(0.01)
    b.close(drain_timeout_s=0.05)
    assert long.done_calls == 1 and len(long.results) + len(long.errors) == 256
    assert long.results and long.errors                   # some planned, the rest refused
    assert all(isinstance(e, ServiceStopping) and e.code == "internal" for e in long.errors.values())
    with pytest.raises(ServiceStopping):
        b.submit(Job(entry=entry, requests=[req()], sink=Sink()))

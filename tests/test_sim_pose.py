"""A pose goal executed on the simulated arm: the plan reply carries its orientation target, and the
execution report measures the hand against it (real service and simulator processes on loopback)."""

from __future__ import annotations

import json
import time

import pytest
import zenoh

from atp.constants import PAPER_GOAL_M
from atp_client import sim
from atp_sim.config import EXECUTION_GOAL_TOLERANCE_M
from atp_sim.launch import client_config, endpoint, free_port, service_process, sim_process

ROBOT = "lwr4"
PREFIX = "atppose"
EXECUTED_ORIENTATION_TOL_RAD = 2e-3   # the planned 1 mrad plus the controller's tracking (~5e-5 rad a joint)


@pytest.fixture(scope="module")
def session():
    service, arm = free_port(), free_port()
    with service_process(service, "model_store", prefix=PREFIX), sim_process(arm, ROBOT, fast=True, prefix=PREFIX):
        with zenoh.open(client_config(endpoint(service), endpoint(arm))) as s:
            sim.wait_for_sim(s, PREFIX, ROBOT)
            yield s


def plan(session, body) -> dict:
    deadline = time.monotonic() + 30.0
    while time.monotonic() < deadline:   # the service may still be loading its model
        for reply in session.get(f"{PREFIX}/plan", payload=json.dumps(body), timeout=30.0):
            assert reply.ok is not None, reply.err.payload.to_bytes()
            return json.loads(reply.ok.payload.to_bytes())
        time.sleep(0.2)
    raise AssertionError("no planning service answered")


@pytest.mark.parametrize("constraint", [{"goal_orientation": {"rpy": [0.0, 1.45, 0.1]}},
                                        {"goal_axis": {"axis": [0, 0, 1], "direction": [0, 0, -1]}}])
def test_the_report_measures_the_hand_against_the_plans_orientation(session, constraint):
    sim.reset(session, PREFIX, ROBOT)
    reply = plan(session, {"goal": list(PAPER_GOAL_M), "c": 1, "constraints": constraint})
    assert reply["goal_orientation"] is not None and reply["goal_orientation_error_rad"] < 0.01
    report = sim.execute(session, PREFIX, ROBOT, reply)
    assert report.success and report.final_goal_error_m < EXECUTION_GOAL_TOLERANCE_M
    assert report.final_orientation_error_rad is not None
    assert report.final_orientation_error_rad < max(EXECUTED_ORIENTATION_TOL_RAD,
                                                    reply["goal_orientation_error_rad"] + EXECUTED_ORIENTATION_TOL_RAD)


def test_without_an_orientation_the_report_has_none(session):
    sim.reset(session, PREFIX, ROBOT)
    reply = plan(session, {"goal": list(PAPER_GOAL_M), "c": 0})
    assert reply["goal_orientation"] is None
    assert sim.execute(session, PREFIX, ROBOT, reply).final_orientation_error_rad is None


def test_a_bad_orientation_in_a_trajectory_is_refused_by_field(session):
    sim.reset(session, PREFIX, ROBOT)
    reply = plan(session, {"goal": list(PAPER_GOAL_M), "c": 0})
    reply["goal_orientation"] = {"quaternion": [0, 0, 0, 0]}
    from atp_client.errors import InvalidArgument
    with pytest.raises(InvalidArgument) as e:
        sim.execute(session, PREFIX, ROBOT, reply)
    assert e.value.field == "goal_orientation.quaternion"

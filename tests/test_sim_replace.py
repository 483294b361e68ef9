"""Trajectory replacement on the arm (ros2_control's joint_trajectory_controller semantics): an execute
during a motion replaces it at its start_time_unix_s (or at once), starting from the reference state of
that instant; the replaced execute replies `replaced`; the state carries motion_id and the reference;
state?at= answers the reference at a future time. A real-time simulator process on loopback."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
import zenoh
from scipy.interpolate import CubicHermiteSpline

from atp.constants import PAPER_GOAL_M
from atp.plan.constraints import Constraints
from atp.plan.planner import Planner, PlanRequest
from atp.store import load_model
from atp_client import sim
from atp_client.errors import InvalidArgument
from atp_sim.config import EXECUTION_GOAL_TOLERANCE_M
from atp_sim.launch import client_config, endpoint, free_port, sim_process

ROBOT = "lwr4"
PREFIX = "atpreplace"
LEAD_S = 0.3
TAKEOVER_TOL_S = 0.05            # the new motion is on the arm within this of its start time (state stream)
STRADDLE_S = 0.0005              # the reference is read this long before and after the takeover instant
CONTINUITY_SLACK_RAD_S = 1e-3    # beyond what the accelerations explain over the straddle


@pytest.fixture(scope="module")
def planner():
    return Planner(load_model("model_store", "lwr4-grasp"))


@pytest.fixture(scope="module")
def session():
    port = free_port()
    with sim_process(port, ROBOT, fast=False, prefix=PREFIX):
        with zenoh.open(client_config(endpoint(port))) as s:
            sim.wait_for_sim(s, PREFIX, ROBOT)
            yield s


def wire(plan, start_time=None) -> dict:
    doc = {"positions": plan.positions.tolist(), "velocities": plan.velocities.tolist(),
           "time_from_start": plan.time_from_start.tolist(), "joint_names": None}
    doc.pop("joint_names")
    if start_time is not None:
        doc["start_time_unix_s"] = start_time
    return doc


def run_in_background(session, doc):
    box = {}
    t = threading.Thread(target=lambda: box.update(report=sim.execute(session, PREFIX, ROBOT, doc)), daemon=True)
    t.start()
    return t, box


def wait_moving(session, timeout=5.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if sim.state(session, PREFIX, ROBOT).moving:
            return
        time.sleep(0.01)
    raise AssertionError("the arm did not start")


def test_a_replacement_takes_over_at_its_start_time(session, planner):
    sim.reset(session, PREFIX, ROBOT)
    first = planner.plan_batch([PlanRequest(goal=PAPER_GOAL_M, c=1, duration_s=4.0)])[0]
    runner, box = run_in_background(session, wire(first))
    wait_moving(session)
    before = sim.state(session, PREFIX, ROBOT).motion_id
    time.sleep(1.0)
    at = time.time() + LEAD_S
    ref = sim.reference_at(session, PREFIX, ROBOT, at)
    assert ref.moving and ref.motion_id == before and 2.0 < ref.remaining_s < 3.0
    goal = (0.05, -0.65, 0.22)
    second = planner.plan_batch([PlanRequest(goal=goal, c=1, duration_s=ref.remaining_s, constraints=Constraints(
        start=tuple(ref.positions), start_velocity=tuple(ref.velocities)))])[0]
    assert not isinstance(second, Exception), second
    report = sim.execute(session, PREFIX, ROBOT, wire(second, start_time=at))
    runner.join(timeout=10)
    assert box["report"].status == "replaced" and not box["report"].success
    assert report.status == "completed" and report.final_goal_error_m < EXECUTION_GOAL_TOLERANCE_M
    assert report.motion_id == before + 1 and box["report"].motion_id == before
    assert np.linalg.norm(np.asarray(report.final_ee_position_m) - goal) < EXECUTION_GOAL_TOLERANCE_M
    # it ran the whole of the second plan from its start time: no time lost, none gained
    assert abs(report.duration_s - second.duration_s) < 1e-9


def max_acceleration(plan) -> float:
    """The largest joint acceleration (rad/s^2) along a plan's cubic Hermite curve, as the arm follows it
    (sampled every millisecond)."""
    curve = CubicHermiteSpline(plan.time_from_start, plan.positions, plan.velocities, axis=0)
    t = np.arange(0.0, plan.time_from_start[-1], 1e-3)
    return float(np.abs(curve(t, 2)).max())


def test_the_reference_is_continuous_across_a_takeover(session, planner):
    """The arm's reference just before and just after the takeover instant: positions and velocities differ
    by no more than the two motions' accelerations explain over that interval (C1 in continuous time); the
    state stream shows the new motion from its start time."""
    sim.reset(session, PREFIX, ROBOT)
    states = []
    sub = sim.subscribe_state(session, PREFIX, ROBOT, states.append)
    try:
        first = planner.plan_batch([PlanRequest(goal=PAPER_GOAL_M, c=1, duration_s=3.0)])[0]
        runner, box = run_in_background(session, wire(first))
        wait_moving(session)
        time.sleep(0.8)
        at = time.time() + LEAD_S
        ref = sim.reference_at(session, PREFIX, ROBOT, at)
        second = planner.plan_batch([PlanRequest(goal=(-0.05, -0.7, 0.25), c=1, duration_s=ref.remaining_s + 0.5,
                                                 constraints=Constraints(start=tuple(ref.positions),
                                                                         start_velocity=tuple(ref.velocities)))])[0]
        replacing, _ = run_in_background(session, wire(second, start_time=at))
        assert wait_registered(session, at, second.duration_s)            # registered, not yet taken over
        before = sim.reference_at(session, PREFIX, ROBOT, at - STRADDLE_S)
        after = sim.reference_at(session, PREFIX, ROBOT, at + STRADDLE_S)
        assert time.time() < at - STRADDLE_S, "the straddling queries came after the takeover"
        replacing.join(timeout=10)
        runner.join(timeout=10)
    finally:
        sub.undeclare()
    h = 2 * STRADDLE_S
    accel = max(max_acceleration(first), max_acceleration(second))
    dv = np.abs(np.asarray(after.velocities) - np.asarray(before.velocities)).max()
    assert dv <= accel * h + CONTINUITY_SLACK_RAD_S, (dv, accel * h)
    dq = np.abs(np.asarray(after.positions) - np.asarray(before.positions)).max()
    speed = max(np.abs(first.velocities).max(), np.abs(second.velocities).max())
    assert dq <= speed * h + 1e-4
    moving = [s for s in states if s.reference is not None and s.moving]
    ids = np.array([s.motion_id for s in moving])
    switch = int(np.flatnonzero(np.diff(ids) > 0)[0]) + 1
    assert abs(moving[switch].unix_time_s - at) < TAKEOVER_TOL_S + 1.0 / moving[0].state_rate_hz


def wait_registered(session, at, duration_s) -> bool:
    """Until shortly before unix time `at`: does the arm's reference at `at` end duration_s after it (the
    replacement starting then is registered)?"""
    while time.time() < at - 0.05:
        if abs(sim.reference_at(session, PREFIX, ROBOT, at).remaining_s - duration_s) < 0.02:
            return True
        time.sleep(0.005)
    return False


def test_a_replacement_away_from_the_reference_is_refused_and_the_motion_goes_on(session, planner):
    sim.reset(session, PREFIX, ROBOT)
    first = planner.plan_batch([PlanRequest(goal=PAPER_GOAL_M, c=0, duration_s=2.5)])[0]
    runner, box = run_in_background(session, wire(first))
    wait_moving(session)
    time.sleep(0.5)
    at = time.time() + LEAD_S
    ref = sim.reference_at(session, PREFIX, ROBOT, at)
    away = planner.plan_batch([PlanRequest(goal=PAPER_GOAL_M, c=0, constraints=Constraints(
        start=tuple(np.asarray(ref.positions) + 0.1), start_velocity=tuple(ref.velocities)))])[0]
    with pytest.raises(InvalidArgument) as e:
        sim.execute(session, PREFIX, ROBOT, wire(away, start_time=at))
    assert e.value.field == "positions"
    at_rest = planner.plan_batch([PlanRequest(goal=PAPER_GOAL_M, c=0, constraints=Constraints(
        start=tuple(ref.positions)))])[0]                            # right place, but from rest
    if np.abs(ref.velocities).max() > 0.05:
        with pytest.raises(InvalidArgument) as e:
            sim.execute(session, PREFIX, ROBOT, wire(at_rest, start_time=at))
        assert e.value.field == "velocities"
    runner.join(timeout=10)
    assert box["report"].status == "completed" and box["report"].success      # untouched


def test_without_a_start_time_it_takes_over_at_once(session, planner):
    sim.reset(session, PREFIX, ROBOT)
    first = planner.plan_batch([PlanRequest(goal=PAPER_GOAL_M, c=0, duration_s=3.0)])[0]
    runner, box = run_in_background(session, wire(first))
    wait_moving(session)
    time.sleep(0.5)
    # planned from the reference a few ms ahead: it is taken on receipt, within the tolerances
    ref = sim.reference_at(session, PREFIX, ROBOT, time.time() + 0.01)
    second = planner.plan_batch([PlanRequest(goal=(0.0, -0.65, 0.25), c=0, duration_s=2.0, constraints=Constraints(
        start=tuple(ref.positions), start_velocity=tuple(ref.velocities)))])[0]
    sent = time.time()
    report = sim.execute(session, PREFIX, ROBOT, wire(second))
    runner.join(timeout=10)
    assert box["report"].status == "replaced" and report.status == "completed"
    assert report.wall_s < second.duration_s + 1.0 and time.time() - sent < second.duration_s + 1.0


def test_state_at_a_time_and_at_rest(session):
    sim.reset(session, PREFIX, ROBOT)
    now = sim.reference_at(session, PREFIX, ROBOT, time.time() + 1.0)
    st = sim.state(session, PREFIX, ROBOT)
    assert not now.moving and now.remaining_s == 0 and max(map(abs, now.velocities)) == 0
    np.testing.assert_allclose(now.positions, st.positions, atol=1e-6)
    assert st.reference is not None and st.unix_time_s == pytest.approx(time.time(), abs=2.0)
    with pytest.raises(InvalidArgument) as e:
        session_get_state_at(session, "soon")
    assert e.value.field == "at"


def session_get_state_at(session, text):
    from atp_client.sim import _query
    _query(session, f"{PREFIX}/sim/{ROBOT}/state?at={text}", None, 5.0)

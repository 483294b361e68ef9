"""The simulated arm as real processes on loopback: `atp-service up`, `atp-sim up`, and this test process
as the client (atp_client.sim over zenoh). Every process has its own 127.0.0.1 port, scouting off."""

from __future__ import annotations

import json
import threading
import time

import numpy as np
import pytest
import zenoh

from atp.constants import PAPER_GOAL_M
from atp.robot.kinematics import get_robot
from atp_client import sim
from atp_client.errors import InvalidArgument
from atp_sim.config import DEFAULT_STATE_RATE_HZ, EXECUTION_GOAL_TOLERANCE_M, START_TOLERANCE_RAD
from atp_sim.launch import client_config, endpoint, free_port, service_process, sim_process

ROBOT = "lwr4"
PREFIX = "atptest"
MODEL_STORE = "model_store"
STILL_TOL_RAD = 1e-4          # a refused trajectory leaves the arm where it was (it settles ~2 urad after a reset)
HELD_TOL_RAD = 1e-3           # after stop, the arm holds (drift over the observation window)
STATE_RATE_REL_TOL = 0.02     # rate of simulated time between state stamps
WALL_RATE_REL_TOL = 0.15      # messages per wall second on a loaded 2-core machine
PLAN_TIMEOUT_S = 30.0
TRACKING_RMS_TOL_RAD = 1e-3   # position control with velocity feed-forward, per joint over the motion


@pytest.fixture(scope="module")
def service_port():
    port = free_port()
    with service_process(port, MODEL_STORE, prefix=PREFIX):
        yield port


@pytest.fixture(scope="module")
def fast_port():
    port = free_port()
    with sim_process(port, ROBOT, fast=True, prefix=PREFIX):
        yield port


@pytest.fixture(scope="module")
def realtime_port():
    port = free_port()
    with sim_process(port, ROBOT, fast=False, prefix=PREFIX + "rt"):
        yield port


@pytest.fixture(scope="module")
def session(service_port, fast_port):
    with zenoh.open(client_config(endpoint(service_port), endpoint(fast_port))) as s:
        sim.wait_for_sim(s, PREFIX, ROBOT)
        yield s


@pytest.fixture(scope="module")
def rt_session(realtime_port):
    with zenoh.open(client_config(endpoint(realtime_port))) as s:
        sim.wait_for_sim(s, PREFIX + "rt", ROBOT)
        yield s


def plan_via_service(session, c: int, start=None, goal=PAPER_GOAL_M) -> dict:
    """One plan from the running service, as its JSON reply dict."""
    req = {"goal": list(goal), "c": c}
    if start is not None:
        req["constraints"] = {"start": list(start)}
    deadline = time.monotonic() + PLAN_TIMEOUT_S
    while True:  # the service may still be loading its models when the first query arrives
        for reply in session.get(f"{PREFIX}/plan", payload=json.dumps(req), timeout=PLAN_TIMEOUT_S):
            if reply.ok is not None:
                return json.loads(reply.ok.payload.to_bytes())
            raise AssertionError(f"plan refused: {reply.err.payload.to_bytes()!r}")
        if time.monotonic() > deadline:
            raise AssertionError("no planning service answered")
        time.sleep(0.2)


def num_codes(session) -> int:
    for reply in session.get(f"{PREFIX}/models", timeout=PLAN_TIMEOUT_S):
        models = json.loads(reply.ok.payload.to_bytes())["models"]
        return next(m["latent_discrete"] for m in models if m["default"])
    raise AssertionError("no models reply")


@pytest.fixture(scope="module")
def home_plan(session):
    sim.reset(session, PREFIX, ROBOT)
    return plan_via_service(session, 0)


# --- execute: the paper's goal for every discrete code -------------------------------------------
def test_every_code_executes_to_the_goal_within_1mm(session):
    k = num_codes(session)
    assert k >= 2
    for c in range(k):
        sim.reset(session, PREFIX, ROBOT)
        plan = plan_via_service(session, c)
        report = sim.execute(session, PREFIX, ROBOT, plan)
        assert report.status == "completed" and not report.cancelled
        assert report.final_goal_error_m < EXECUTION_GOAL_TOLERANCE_M, (c, report.final_goal_error_m)
        assert report.success
        assert report.goal_source == "plan"
        np.testing.assert_allclose(report.goal_m, PAPER_GOAL_M)
        assert len(report.tracking_rms_rad) == len(report.tracking_max_rad) == 7
        assert all(0 <= r <= m for r, m in zip(report.tracking_rms_rad, report.tracking_max_rad))
        assert max(report.tracking_rms_rad) < TRACKING_RMS_TOL_RAD
        assert report.executed_s == pytest.approx(report.duration_s + report.settle_s, abs=0.01)
        after = sim.state(session, PREFIX, ROBOT)
        assert np.linalg.norm(np.array(after.ee_position_m) - PAPER_GOAL_M) < EXECUTION_GOAL_TOLERANCE_M


def test_plan_from_elsewhere_uses_the_arm_joints_as_start(session):
    robot = get_robot(ROBOT)
    elsewhere = robot.home + np.array([0.3, 0.2, -0.2, 0.25, 0.1, -0.2, 0.3])
    sim.reset(session, PREFIX, ROBOT, positions=elsewhere)
    q_now = sim.state(session, PREFIX, ROBOT).positions
    plan = plan_via_service(session, 1, start=q_now)
    report = sim.execute(session, PREFIX, ROBOT, plan)
    assert report.start_offset_rad < 1e-3
    assert report.final_goal_error_m < EXECUTION_GOAL_TOLERANCE_M


# --- refusals: the arm does not move ------------------------------------------------------------
def _assert_refused_without_moving(session, trajectory, field: str, match: str):
    before = sim.state(session, PREFIX, ROBOT)
    with pytest.raises(InvalidArgument, match=match) as info:
        sim.execute(session, PREFIX, ROBOT, trajectory)
    assert info.value.field == field
    time.sleep(0.2)
    after = sim.state(session, PREFIX, ROBOT)
    assert after.sim_time_s > before.sim_time_s          # the simulation runs on: the arm holds still
    assert not after.moving
    np.testing.assert_allclose(after.positions, before.positions, atol=STILL_TOL_RAD)


def test_refuses_beyond_joint_limits(session, home_plan):
    robot = get_robot(ROBOT)
    sim.reset(session, PREFIX, ROBOT)
    bad = json.loads(json.dumps(home_plan))
    for t in range(20, 30):
        bad["positions"][t][1] = float(robot.upper[1]) + 0.05
    _assert_refused_without_moving(session, bad, "positions", "outside its limits")


def test_refuses_beyond_velocity_limits(session, home_plan):
    sim.reset(session, PREFIX, ROBOT)
    fast = dict(home_plan, time_from_start=[t / 5 for t in home_plan["time_from_start"]],
                velocities=[[v * 5 for v in row] for row in home_plan["velocities"]])
    _assert_refused_without_moving(session, fast, "velocities", "exceeds its limit")
    no_velocities = {k: v for k, v in fast.items() if k != "velocities"}
    _assert_refused_without_moving(session, no_velocities, "time_from_start", "its limit")


def test_refuses_a_start_away_from_the_arm(session, home_plan):
    sim.reset(session, PREFIX, ROBOT)
    away = json.loads(json.dumps(home_plan))
    shift = np.linspace(4 * START_TOLERANCE_RAD, 0.0, len(away["positions"]))
    for row, s in zip(away["positions"], shift):
        row[0] += float(s)
    _assert_refused_without_moving(session, away, "start", "away from the arm")


def test_refuses_wrong_joint_names_and_count(session, home_plan):
    sim.reset(session, PREFIX, ROBOT)
    renamed = dict(home_plan, joint_names=["a"] + home_plan["joint_names"][1:])
    _assert_refused_without_moving(session, renamed, "joint_names", "do not match")
    six = {"positions": [row[:6] for row in home_plan["positions"]], "time_from_start": home_plan["time_from_start"]}
    _assert_refused_without_moving(session, six, "positions", "expected 7 joints")


def test_bare_positions_and_times_execute(session, home_plan):
    sim.reset(session, PREFIX, ROBOT)
    bare = {"positions": home_plan["positions"], "time_from_start": home_plan["time_from_start"]}
    report = sim.execute(session, PREFIX, ROBOT, bare)
    assert report.goal_source == "last_waypoint"
    assert report.final_waypoint_error_m < EXECUTION_GOAL_TOLERANCE_M


def test_the_arm_keys_answer_as_the_sim_keys(session, home_plan):
    """<prefix>/arm/<robot>/{execute,state,stop}: what every atp arm answers (the ROS 2 bridge too)."""
    sim.reset(session, PREFIX, ROBOT)
    state = sim.state(session, PREFIX, None, arm=ROBOT)
    np.testing.assert_allclose(state.positions, sim.state(session, PREFIX, ROBOT).positions, atol=STILL_TOL_RAD)
    report = sim.execute(session, PREFIX, None, home_plan, arm=ROBOT)
    assert report.status == "completed" and report.success
    assert sim.stop(session, PREFIX, None, arm=ROBOT)["stopped"] is False
    seen = []
    sub = sim.subscribe_state(session, PREFIX, None, seen.append, arm=ROBOT)
    try:
        time.sleep(0.3)
    finally:
        sub.undeclare()
    assert seen and seen[-1].robot == ROBOT
    alive = [str(r.ok.key_expr) for r in session.liveliness().get(f"{PREFIX}/alive/arm/*", timeout=5) if r.ok]
    assert alive == [f"{PREFIX}/alive/arm/{ROBOT}"]
    with pytest.raises(InvalidArgument) as info:          # refusals are the simulator's, on either key
        sim.execute(session, PREFIX, None, dict(home_plan, joint_names=["a"] + home_plan["joint_names"][1:]), arm=ROBOT)
    assert info.value.field == "joint_names"


# --- stop, reset, state stream (real time) ------------------------------------------------------
STOP_AFTER_S = 1.0


def test_stop_halts_a_running_motion(rt_session):
    prefix = PREFIX + "rt"
    robot = get_robot(ROBOT)
    sim.reset(rt_session, prefix, ROBOT)
    from atp.plan.planner import Planner, PlanRequest   # planned here: this sim's session has no service
    from atp.store import load_model

    res = Planner(load_model(MODEL_STORE, "lwr4-grasp")).plan_batch([PlanRequest(goal=PAPER_GOAL_M, c=0)])[0]
    plan = {"joint_names": list(robot.joint_names), "positions": res.positions, "velocities": res.velocities,
            "time_from_start": res.time_from_start, "goal": list(PAPER_GOAL_M)}
    box = {}
    runner = threading.Thread(target=lambda: box.update(report=sim.execute(rt_session, prefix, ROBOT, plan)))
    runner.start()
    time.sleep(STOP_AFTER_S)
    assert sim.state(rt_session, prefix, ROBOT).moving
    with pytest.raises(InvalidArgument, match="reference of the motion it would replace") as busy:
        sim.execute(rt_session, prefix, ROBOT, plan)     # a replacement must start at the reference: this one is home
    assert busy.value.field == "positions"
    stopped = sim.stop(rt_session, prefix, ROBOT)
    runner.join(timeout=10)
    report = box["report"]
    assert stopped["stopped"] is True
    assert report.cancelled and report.status == "cancelled" and not report.success
    assert report.executed_s < res.duration_s / 2
    assert report.final_goal_error_m > 0.05      # it stopped well short of the goal
    first = sim.state(rt_session, prefix, ROBOT)
    time.sleep(0.3)
    second = sim.state(rt_session, prefix, ROBOT)
    assert not second.moving
    np.testing.assert_allclose(second.positions, first.positions, atol=HELD_TOL_RAD)
    np.testing.assert_allclose(second.positions, stopped["positions"], atol=HELD_TOL_RAD)
    assert sim.stop(rt_session, prefix, ROBOT)["stopped"] is False

    home = sim.reset(rt_session, prefix, ROBOT)
    np.testing.assert_allclose(home["positions"], robot.home)
    np.testing.assert_allclose(sim.state(rt_session, prefix, ROBOT).positions, robot.home, atol=HELD_TOL_RAD)


def test_state_stream_arrives_at_its_stated_rate(rt_session):
    prefix = PREFIX + "rt"
    samples = []
    sub = sim.subscribe_state(rt_session, prefix, ROBOT, lambda s: samples.append((time.monotonic(), s)))
    time.sleep(2.0)
    sub.undeclare()
    assert len(samples) > 50
    walls = np.array([w for w, _ in samples])
    stamps = np.array([s.sim_time_s for _, s in samples])
    assert np.all(np.diff(stamps) > 0)
    sim_rate = (len(stamps) - 1) / (stamps[-1] - stamps[0])
    wall_rate = (len(walls) - 1) / (walls[-1] - walls[0])
    assert sim_rate == pytest.approx(DEFAULT_STATE_RATE_HZ, rel=STATE_RATE_REL_TOL)
    assert wall_rate == pytest.approx(DEFAULT_STATE_RATE_HZ, rel=WALL_RATE_REL_TOL)
    s = samples[-1][1]
    assert len(s.positions) == len(s.velocities) == 7 and len(s.ee_position_m) == 3
    np.testing.assert_allclose(np.array(s.ee_rotation) @ np.array(s.ee_rotation).T, np.eye(3), atol=1e-6)


# --- pictures -----------------------------------------------------------------------------------
def test_render_a_plan_and_its_execution(session, home_plan, tmp_path):
    sim.reset(session, PREFIX, ROBOT)
    report = sim.execute(session, PREFIX, ROBOT, home_plan)
    png = sim.render(session, PREFIX, ROBOT, home_plan, report, title="c=0")
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000
    with pytest.raises(InvalidArgument, match="execution report"):
        sim.render(session, PREFIX, ROBOT, {"positions": [[0.0] * 7] * 2, "time_from_start": [0, 1]},
                   report={"executed": "nonsense"})


# --- the client: Client.plan_and_execute and `atp plan --execute --png` -------------------------
def test_client_plans_from_the_arm_and_executes(session, service_port, fast_port):
    from atp_client.client import Client

    robot = get_robot(ROBOT)
    sim.reset(session, PREFIX, ROBOT, positions=robot.home + 0.1)
    with Client(connect=[endpoint(service_port), endpoint(fast_port)], multicast_scouting=False,
                prefix=PREFIX, timeout_s=PLAN_TIMEOUT_S) as client:
        plan, report = client.plan_and_execute(PAPER_GOAL_M, c=1, robot=ROBOT)
        np.testing.assert_allclose(plan.positions[0], robot.home + 0.1, atol=STILL_TOL_RAD)
        assert report.final_goal_error_m < EXECUTION_GOAL_TOLERANCE_M
        again = client.execute({"positions": [plan.positions[-1].tolist()] * 2, "time_from_start": [0.0, 0.5]},
                               robot=ROBOT)
        assert again.final_goal_error_m < EXECUTION_GOAL_TOLERANCE_M
        # the same arm through <prefix>/arm/<name>/, the keys every atp arm answers (a ROS 2 arm too)
        plan, report = client.plan_and_execute((0.05, -0.65, 0.25), c=0, arm=ROBOT)
        assert report.final_goal_error_m < EXECUTION_GOAL_TOLERANCE_M
        back = client.execute({"positions": [plan.positions[-1].tolist()] * 2, "time_from_start": [0.0, 0.5]},
                              arm=ROBOT)
        assert back.status == "completed"


def test_atp_cli_plan_execute_png(session, service_port, fast_port, tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    sim.reset(session, PREFIX, ROBOT, positions=get_robot(ROBOT).home - 0.1)
    png = tmp_path / "plan.png"
    exe = str(Path(sys.executable).with_name("atp"))
    run = subprocess.run([exe, "plan", "--goal", "0,-0.7,0.2", "--c", "2", "--execute", "--png", str(png), "--json",
                          "--connect", endpoint(service_port), "--connect", endpoint(fast_port),
                          "--no-multicast-scouting", "--prefix", PREFIX, "--timeout", str(PLAN_TIMEOUT_S)],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    plan_line, report_line = run.stdout.strip().splitlines()
    report = sim.ExecutionReport.model_validate_json(report_line)
    assert report.final_goal_error_m < EXECUTION_GOAL_TOLERANCE_M and json.loads(plan_line)["c"] == 2
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

"""A secured cell on loopback, with the project's real processes and the committed configs of
deploy/zenoh/: `atp-router up` (TLS with client certificates, user-password authentication, access
control), `atp-service up` and `atp-sim up` as clients of it, and stations (this test process, and
the `atp` CLI) as users `planner` and `operator`.

What it proves: who cannot connect at all (no user, wrong password, no certificate, a foreign CA,
plain TCP); a planner plans, reads the arm and stops it, but its execute and reset never reach the
arm (the arm does not move) and it gets the clear error; an operator executes and resets. The same on
the arm keys every arm answers (atp/arm/<name>/...): the simulator's, and a ROS 2 arm's (`atp-ros2 up`
as user "arm", its ROS 2 graph a stand-in on a router of its own).
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from atp_client import Client, ConnectError, ServiceUnavailable, sim
from atp_client.errors import NO_ANSWER_HINT, InvalidArgument
from atp_client.zconfig import ZenohSettings
from atp_service import certs
from cell_support import (DEPLOY, CellSecrets, arm_process, cfg_args, free_port, router_process, running, service_process,
                          tls_endpoint)

pytestmark = pytest.mark.timeout(240)

ROBOT = "lwr4"
PREFIX = "atp"                 # the prefix the committed access control rules name
GOAL = [0.0, -0.7, 0.2]
STILL_TOL_RAD = 1e-4           # an arm that was not moved (it settles to ~2 urad after a reset)
WATCH_S = 0.5                  # how long the arm is watched after a denied execute
STOP_AFTER_S = 1.0             # into a real-time motion of a few seconds
CLIENT_TIMEOUT_S = 20.0


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    secrets = CellSecrets.make(tmp_path_factory.mktemp("cell") / "secrets")
    port = free_port()
    router = router_process(secrets, port)
    with running([router], [service_process(secrets, port, "cell-svc"), arm_process(secrets, port, ROBOT, fast=False)]):
        yield secrets, port, router


def station(cell, user: str, **kw) -> Client:
    secrets, port, _ = cell
    return Client(settings=secrets.settings(user, port, **kw), timeout_s=CLIENT_TIMEOUT_S)


def _ready_station(cell, user: str):
    with station(cell, user) as c:
        c.wait_for_service(timeout_s=60)
        sim.wait_for_sim(c.session, PREFIX, ROBOT)
        yield c


@pytest.fixture(scope="module")
def planner(cell):
    yield from _ready_station(cell, "planner")


@pytest.fixture(scope="module")
def operator(cell):
    yield from _ready_station(cell, "operator")


def test_the_router_says_what_it_enforces(cell):
    _, port, router = cell
    ready = next(line for line in router.output if "atp-router ready" in line)
    assert f"listen=['{tls_endpoint(port)}']" in ready
    assert "tls=mtls" in ready and "usrpwd=on" in ready and "access_control=on(default deny, 5 policies)" in ready


# --- who cannot connect ------------------------------------------------------------------------
@pytest.mark.parametrize("who", ["wrong password", "unknown user", "no user", "no certificate", "foreign CA"])
def test_refused_clients_cannot_connect(cell, who, tmp_path):
    secrets, port, _ = cell
    tls = "transport/link/tls/"
    kw, extra = {}, []
    if who == "wrong password":
        kw = {"password": secrets.passwords["planner"] + "x"}
    elif who == "unknown user":
        extra = [("transport/auth/usrpwd/user", '"mallory"')]
    elif who == "no user":
        extra = [("transport/auth/usrpwd/user", "null"), ("transport/auth/usrpwd/password", "null")]
    elif who == "no certificate":
        kw = {"cert": None}
    else:   # a certificate signed by another CA, and trusting that CA
        certs.make_ca(tmp_path)
        certs.issue(tmp_path, "station")
        extra = [(tls + k, json.dumps(str(tmp_path / v))) for k, v in
                 (("connect_certificate", "station.pem"), ("connect_private_key", "station.key"))]
    base = secrets.settings("planner", port, **kw)
    settings = ZenohSettings(config_file=base.config_file, connect=base.connect, overrides=base.overrides + tuple(extra))
    with pytest.raises(ConnectError, match="cannot open a zenoh session.*certificate signed by the cell's CA"):
        Client(settings=settings)
    # the same session settings with the planner's own credentials do connect
    with Client(settings=secrets.settings("planner", port)) as ok:
        assert ok.session.info.routers_zid()


def test_plain_tcp_to_the_tls_listener_is_refused(cell):
    _, port, _ = cell
    with pytest.raises(ConnectError):
        Client(mode="client", connect=[f"tcp/127.0.0.1:{port}"], multicast_scouting=False)


def test_an_anonymous_peer_opens_but_cannot_plan(cell):
    """A peer keeps its session open when its connect endpoint refuses it, so the refusal shows up on
    the first query: the clear error, not a bare timeout."""
    _, port, _ = cell
    with Client(mode="peer", connect=[tls_endpoint(port)], listen=[], multicast_scouting=False, timeout_s=3.0) as c:
        t0 = time.monotonic()
        with pytest.raises(ServiceUnavailable, match=f"no answer on atp/plan: {NO_ANSWER_HINT}"):
            c.plan(GOAL, c=1)
        assert time.monotonic() - t0 < 10.0


# --- planner: plans, watches, stops; never moves the arm ----------------------------------------
def test_planner_plans_streams_and_reads_the_arm(planner):
    state = sim.state(planner.session, PREFIX, ROBOT)
    plan = planner.plan(GOAL, c=1, start=state.positions)
    assert plan.instance == "cell-svc" and plan.goal_error_m < 1e-4
    k = planner.models()["models"][0]["latent_discrete"]
    assert sorted(p.c for p in planner.plans(GOAL, codes="all")) == list(range(k))    # a stream
    assert planner.encode(plan).c in range(k)
    assert planner.health()["status"] == "ok"
    seen = []
    sub = sim.subscribe_state(planner.session, PREFIX, ROBOT, seen.append)
    time.sleep(0.3)
    sub.undeclare()
    assert len(seen) >= 5 and seen[-1].robot == ROBOT           # the state stream reaches a planner


def test_planner_reads_what_the_tuning_page_draws(planner):
    """atp/model and atp/model/file (atp-ui's model detail and robot files) pass the router for a planner."""
    detail = planner.model_detail()
    assert detail["instance"] == "cell-svc" and detail["robot"]["files"]
    urdf = planner.model_file(detail["robot"]["urdf"])
    assert b"<robot" in urdf


def test_a_station_publishes_a_scene_the_service_plans_against(planner):
    """atp/scene/<name> passes the router: a station's put reaches the service, whose plans name it."""
    obstacle = {"shape": "sphere", "center": [0.6, 0.4, 0.9], "radius": 0.05, "name": "far"}
    planner.session.put(f"{PREFIX}/scene/cellscene", json.dumps({"obstacles": [obstacle]}))
    deadline = time.monotonic() + 10.0
    while True:
        try:
            plan = planner.plan(GOAL, c=1, scene="cellscene")
            break
        except InvalidArgument:          # "nothing was put on it yet": the put is on its way
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)
    assert [s["name"] for s in plan.scenes] == ["cellscene"] and plan.scenes[0]["version"] >= 1
    assert plan.min_clearance_m is not None and plan.min_clearance_m > 0.01
    # atp/scenes passes too: the page draws a plan's scenes from it
    held = planner.scenes("cellscene")
    assert [sc["obstacles"] for sc in held] == [[obstacle]] and held[0]["version"] == plan.scenes[0]["version"]


def test_planner_cannot_execute_or_reset_and_the_arm_does_not_move(planner, operator):
    sim.reset(operator.session, PREFIX, ROBOT)
    time.sleep(0.2)
    before = sim.state(planner.session, PREFIX, ROBOT)
    plan = planner.plan(GOAL, c=1, start=before.positions)
    watched = []      # the operator watches the arm while the planner tries to move it
    sub = sim.subscribe_state(operator.session, PREFIX, ROBOT, watched.append)
    try:
        for attempt in (lambda: planner.execute(plan, robot=ROBOT),
                        lambda: sim.reset(planner.session, PREFIX, ROBOT, positions=plan.positions[-1])):
            t0 = time.monotonic()
            with pytest.raises(ServiceUnavailable) as info:
                attempt()
            assert time.monotonic() - t0 < 5.0       # dropped at the router: an answer, not a timeout
            assert str(info.value).startswith("no answer on atp/sim/lwr4/") and NO_ANSWER_HINT in str(info.value)
        time.sleep(WATCH_S)
    finally:
        sub.undeclare()
    after = sim.state(planner.session, PREFIX, ROBOT)
    assert after.sim_time_s > before.sim_time_s                # the arm's simulation runs on
    assert watched and not any(s.moving for s in watched)
    for s in [*watched, after]:
        np.testing.assert_allclose(s.positions, before.positions, atol=STILL_TOL_RAD)
    assert planner.reachable(robot=ROBOT, keys=[f"atp/sim/{ROBOT}/execute", f"atp/sim/{ROBOT}/reset"]) == \
        {f"atp/sim/{ROBOT}/execute": False, f"atp/sim/{ROBOT}/reset": False}


# --- operator: moves the arm ---------------------------------------------------------------------
def test_operator_executes_and_resets(operator):
    sim.reset(operator.session, PREFIX, ROBOT)
    plan, report = operator.plan_and_execute(GOAL, c=1, robot=ROBOT)
    assert report.status == "completed" and report.success
    after = sim.state(operator.session, PREFIX, ROBOT)
    np.testing.assert_allclose(after.positions, plan.positions[-1], atol=1e-3)
    home = sim.reset(operator.session, PREFIX, ROBOT)
    np.testing.assert_allclose(sim.state(operator.session, PREFIX, ROBOT).positions, home["positions"], atol=1e-3)


@pytest.mark.parametrize("stopper", ["planner", "operator"])
def test_stop_works_for_both(cell, operator, stopper):
    """The operator starts a real-time motion; a second station (planner or operator) halts it."""
    sim.reset(operator.session, PREFIX, ROBOT)
    plan = operator.plan(GOAL, c=0, start=sim.state(operator.session, PREFIX, ROBOT).positions)
    box = {}
    runner = threading.Thread(target=lambda: box.update(report=operator.execute(plan, robot=ROBOT)))
    with station(cell, stopper) as other:
        sim.wait_for_sim(other.session, PREFIX, ROBOT)
        runner.start()
        time.sleep(STOP_AFTER_S)
        assert sim.state(other.session, PREFIX, ROBOT).moving
        stopped = sim.stop(other.session, PREFIX, ROBOT)
        runner.join(timeout=30)
    assert stopped["stopped"] is True
    report = box["report"]
    assert report.cancelled and report.status == "cancelled"
    assert report.executed_s < plan.duration_s
    sim.reset(operator.session, PREFIX, ROBOT)


# --- the atp CLI: which keys it reaches, and the clear error ----------------------------------------
def _atp(cell, user: str, *args: str) -> subprocess.CompletedProcess:
    secrets, port, _ = cell
    exe = [sys.executable, "-m", "atp_client.cli"]
    cmd = [*exe, args[0], "--config", str(DEPLOY / f"{user}.json5"), "--connect", tls_endpoint(port),
           *cfg_args(secrets.client_overrides(user)), *args[1:]]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120)


def test_atp_health_lists_the_keys_each_role_reaches(cell):
    moving = {f"atp/sim/{ROBOT}/execute", f"atp/sim/{ROBOT}/reset"}
    for user, may_move in (("planner", False), ("operator", True)):
        out = _atp(cell, user, "health", "--json")
        assert out.returncode == 0, out.stderr
        doc = json.loads(out.stdout)
        assert doc["health"]["status"] == "ok" and doc["health"]["instance"] == "cell-svc"
        reach = doc["reachable"]
        assert all(v for k, v in reach.items() if k not in moving), reach
        assert all(reach[k] is may_move for k in moving), (user, reach)
    text = _atp(cell, "planner", "health").stdout
    assert "keys this session reaches:" in text and f"(no: {NO_ANSWER_HINT})" in text


def test_atp_plan_execute_as_planner_is_the_clear_error(cell, operator):
    sim.reset(operator.session, PREFIX, ROBOT)
    time.sleep(0.2)
    before = sim.state(operator.session, PREFIX, ROBOT)
    out = _atp(cell, "planner", "plan", "--goal", "0,-0.7,0.2", "--c", "1", "--execute")
    assert out.returncode == 4
    assert "plan from lwr4-grasp" in out.stdout and "after projection" in out.stdout     # it planned
    assert f"no answer on atp/sim/{ROBOT}/execute: {NO_ANSWER_HINT}" in out.stderr
    np.testing.assert_allclose(sim.state(operator.session, PREFIX, ROBOT).positions, before.positions, atol=STILL_TOL_RAD)


# --- the arm keys, atp/arm/<name>/..., on the simulator and on a ROS 2 arm -----------------------------
def test_arm_keys_planner_reads_and_stops_but_cannot_execute(planner, operator):
    sim.reset(operator.session, PREFIX, ROBOT)
    time.sleep(0.2)
    before = sim.state(planner.session, PREFIX, None, arm=ROBOT)
    plan = planner.plan(GOAL, c=1, start=before.positions)
    with pytest.raises(ServiceUnavailable) as info:
        sim.execute(planner.session, PREFIX, None, plan, arm=ROBOT)
    assert str(info.value).startswith(f"no answer on atp/arm/{ROBOT}/execute: {NO_ANSWER_HINT}")
    assert sim.stop(planner.session, PREFIX, None, arm=ROBOT)["stopped"] is False
    time.sleep(WATCH_S)
    np.testing.assert_allclose(sim.state(operator.session, PREFIX, ROBOT).positions, before.positions, atol=STILL_TOL_RAD)
    report = sim.execute(operator.session, PREFIX, None, plan, arm=ROBOT)
    assert report.status == "completed" and report.success
    sim.reset(operator.session, PREFIX, ROBOT)


@pytest.fixture(scope="module")
def ros_arm(cell, tmp_path_factory):
    """A stand-in ROS 2 arm on a graph router of its own, and `atp-ros2 up` as user "arm" in the cell,
    reaching that graph over its own session (--ros-connect)."""
    from atp_ros2.cli import READY_LINE as BRIDGE_READY
    from atp_sim.launch import Process
    from cell_support import _bin
    from test_ros2_bridge import standin_process

    secrets, port, _ = cell
    log = tmp_path_factory.mktemp("cell-ros2") / "controller.jsonl"
    graph_port = free_port()
    bridge = Process([_bin("atp-ros2"), "up", "--name", "ros_arm", "--controller", "arm_controller", "--robot", ROBOT,
                      "--config", str(DEPLOY / "arm.json5"), "--connect", tls_endpoint(port),
                      *cfg_args(secrets.client_overrides("arm")), "--ros-connect", f"tcp/127.0.0.1:{graph_port}"],
                     BRIDGE_READY, "atp-ros2 in the cell")
    with standin_process(graph_port, log), bridge:
        yield log


def test_a_ros2_arm_in_the_cell_moves_for_operators_only(planner, operator, ros_arm):
    log = ros_arm
    state = sim.wait_for_sim(planner.session, PREFIX, None, arm="ros_arm")
    plan = planner.plan(GOAL, c=1, start=state.positions)
    with pytest.raises(ServiceUnavailable, match="no answer on atp/arm/ros_arm/execute"):
        sim.execute(planner.session, PREFIX, None, plan, arm="ros_arm")
    time.sleep(WATCH_S)
    assert not log.exists() or log.read_text() == ""                 # nothing reached the controller
    report = sim.execute(operator.session, PREFIX, None, plan, arm="ros_arm")
    assert report.status == "completed" and report.success and report.interface == "topic"
    assert [json.loads(line)["kind"] for line in log.read_text().splitlines()] == ["topic"]
    assert sim.stop(planner.session, PREFIX, None, arm="ros_arm")["stopped"] is False    # stop: for everyone

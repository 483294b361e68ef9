"""`atp-ros2 up` end to end, as real processes on loopback: a stand-in ROS 2 arm (tests/ros2_standin_arm.py:
a joint_state_broadcaster and a joint_trajectory_controller on rmw_zenoh's keys, its zenoh session the
graph's router), `atp-service up` planning, two bridges (topic and action interface), and this test
process as the client. Then the same over zenoh-bridge-ros2dds's key layout.

What it shows: the controller receives exactly the plan's points and times; a plan that does not start
at the arm is refused and nothing is published; stop halts the arm on either interface; a joint state
older than 0.5 s is an error, not an old answer; the bridge is visible in the ROS 2 graph (liveliness).
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from atp.constants import PAPER_GOAL_M
from atp.robot.kinematics import get_robot
from atp_client import Client, sim
from atp_client.errors import InternalError, InvalidArgument
from atp_client.zconfig import ZenohSettings
from atp_ros2.cli import READY_LINE
from atp_ros2.config import STATE_STALE_S
from atp_ros2.idl import Registry
from atp_ros2.interfaces import DEFINITIONS
from atp_ros2.typehash import type_hash
from atp_sim.config import EXECUTION_GOAL_TOLERANCE_M
from atp_sim.launch import Process, _bin, client_config, endpoint, free_port, service_process

pytestmark = pytest.mark.timeout(300)

PREFIX = "atpros"
ROBOT = get_robot("lwr4")
STANDIN = Path(__file__).with_name("ros2_standin_arm.py")
CONTROLLER = "arm_controller"
TIME_TOL_S = 1e-9                   # time_from_start travels as sec + nanosec
STOP_AFTER_S = 0.8
TRACKING_MAX_RAD = 0.02            # ~15 ms of latency at the plan's fastest joint
HELD_TOL_RAD = 1e-12                # the stand-in holds exactly where it stopped
RATE_REL_TOL = 0.2                  # the stand-in's 100 Hz joint states, measured on a loaded machine
FJT = "control_msgs/action/FollowJointTrajectory"


def action_hashes() -> dict:
    reg = Registry(DEFINITIONS)
    return {"send_goal": type_hash(reg, FJT + "_SendGoal"), "get_result": type_hash(reg, FJT + "_GetResult"),
            "cancel_goal": type_hash(reg, "action_msgs/srv/CancelGoal")}


def standin_process(port: int, log: Path, layout: str = "rmw_zenoh") -> Process:
    argv = [sys.executable, str(STANDIN), "--listen", endpoint(port), "--joints", ",".join(ROBOT.joint_names),
            "--home", ",".join(repr(float(v)) for v in ROBOT.home), "--log", str(log), "--layout", layout,
            "--action-hashes", json.dumps(action_hashes()), "--attach-every", "2"]
    return Process(argv, "standin ready", f"stand-in arm ({layout}, port {port})")


def bridge_process(port: int, name: str, interface: str = "topic", keys: str = "rmw_zenoh",
                   node_name: str = "atp_bridge") -> Process:
    argv = [_bin("atp-ros2"), "up", "--name", name, "--controller", CONTROLLER, "--interface", interface, "--keys", keys,
            "--node-name", node_name, "--robot", "lwr4", "--connect", endpoint(port), "--no-multicast-scouting",
            "--prefix", PREFIX]
    return Process(argv, READY_LINE, f"atp-ros2 {name}")


def read_log(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()] if path.exists() else []


@pytest.fixture(scope="module")
def graph(tmp_path_factory):
    """The stand-in arm, the service, two bridges -> (ports, log path)."""
    log = tmp_path_factory.mktemp("ros2") / "controller.jsonl"
    arm_port, service_port = free_port(), free_port()
    with standin_process(arm_port, log), service_process(service_port, "model_store", prefix=PREFIX), \
            bridge_process(arm_port, "ros_topic"), \
            bridge_process(arm_port, "ros_action", "action", node_name="atp_bridge_action"):
        yield arm_port, service_port, log


@pytest.fixture(scope="module")
def client(graph):
    arm_port, service_port, _ = graph
    settings = ZenohSettings(mode="peer", listen=("tcp/127.0.0.1:0",), multicast_scouting=False,
                             connect=(endpoint(arm_port), endpoint(service_port)))
    with Client(settings=settings, prefix=PREFIX, timeout_s=30) as c:
        c.wait_for_service(timeout_s=60)
        for arm in ("ros_topic", "ros_action"):
            sim.wait_for_sim(c.session, PREFIX, None, arm=arm)
        yield c


def _times(entry: dict) -> np.ndarray:
    return np.array([p["time_from_start"][0] + p["time_from_start"][1] * 1e-9 for p in entry["points"]])


def assert_received_exactly(entry: dict, plan) -> None:
    assert entry["joint_names"] == list(plan.joint_names)
    assert [p["positions"] for p in entry["points"]] == plan.positions.tolist()        # bit for bit
    assert [p["velocities"] for p in entry["points"]] == plan.velocities.tolist()
    np.testing.assert_allclose(_times(entry), plan.time_from_start, rtol=0, atol=TIME_TOL_S)


def live_tokens(session, key: str, want: int, timeout_s: float = 10.0) -> list[str]:
    """The liveliness tokens under key, asked until at least `want` are seen (discovery between peers
    settles over a moment) or the time is up."""
    deadline = time.monotonic() + timeout_s
    while True:
        found = sorted(str(r.ok.key_expr) for r in session.liveliness().get(key, timeout=2) if r.ok)
        if len(found) >= want or time.monotonic() > deadline:
            return found
        time.sleep(0.2)


def test_the_bridge_is_in_the_ros2_graph(client):
    # node + 2 (topic bridge: publisher, subscription) + node + 4 (action bridge: 3 service clients, its
    # subscription), and the stand-in's 3
    tokens = live_tokens(client.session, "@ros2_lv/0/**", want=11)
    js = type_hash(Registry(DEFINITIONS), "sensor_msgs/msg/JointState")
    ours = [t for t in tokens if "/atp_bridge" in t]
    assert len(ours) == 8, ours
    assert any(t.endswith("/NN/%/%/atp_bridge") for t in ours) and any(t.endswith("/NN/%/%/atp_bridge_action") for t in ours)
    assert any(f"/MS/%/%/atp_bridge/%joint_states/sensor_msgs::msg::dds_::JointState_/{js}/::,10:,:,:,," in t for t in ours)
    assert any(f"/MP/%/%/atp_bridge/%{CONTROLLER}%joint_trajectory/trajectory_msgs::msg::dds_::JointTrajectory_/" in t
               for t in ours)
    for leaf, h in action_hashes().items():
        assert any(f"/SC/%/%/atp_bridge_action/%{CONTROLLER}%follow_joint_trajectory%_action%{leaf}/" in t and h in t
                   for t in ours), leaf
    alive = live_tokens(client.session, f"{PREFIX}/alive/arm/*", want=2)
    assert alive == [f"{PREFIX}/alive/arm/ros_action", f"{PREFIX}/alive/arm/ros_topic"]


def test_state_comes_from_the_joint_states(client):
    s = sim.state(client.session, PREFIX, None, arm="ros_topic")
    assert s.joint_names == list(ROBOT.joint_names)          # matched by name: the stand-in sends them reversed
    np.testing.assert_allclose(s.ee_position_m, ROBOT.fk(np.array(s.positions)), atol=1e-12)
    # Half of the stand-in's joint states come without an attachment: all of them are read.
    assert abs(s.state_rate_hz - 100.0) < 100.0 * RATE_REL_TOL, s.state_rate_hz


def test_topic_interface_executes_exactly_the_plan(client, graph):
    log = graph[2]
    before = len(read_log(log))
    plan, report = sim.plan_and_execute(client, PAPER_GOAL_M, 1, robot=None, arm="ros_topic")
    entries = read_log(log)[before:]
    assert [e["kind"] for e in entries] == ["topic"] and entries[0]["attachment"]
    assert_received_exactly(entries[0], plan)
    assert report.status == "completed" and report.success, report
    assert report.final_goal_error_m < EXECUTION_GOAL_TOLERANCE_M
    assert report.duration_s == pytest.approx(plan.duration_s) and report.executed_s >= plan.duration_s
    # The stand-in tracks its reference exactly, from when the trajectory reached it: what is left is the
    # command's latency (transport, decoding) times the joints' speed (~1 rad/s here).
    assert max(report.tracking_max_rad) < TRACKING_MAX_RAD and report.executed.positions


def test_a_plan_away_from_the_arm_is_refused_and_nothing_is_published(client, graph):
    log = graph[2]
    here = np.array(sim.state(client.session, PREFIX, None, arm="ros_topic").positions)
    plan = client.plan(PAPER_GOAL_M, c=1, start=(here + np.array([0.2, 0, 0, 0, 0, 0, 0])).tolist())
    before = len(read_log(log))
    with pytest.raises(InvalidArgument) as info:
        sim.execute(client.session, PREFIX, None, plan, arm="ros_topic")
    assert info.value.field == "start" and "0.2000 rad away from the arm" in str(info.value)
    time.sleep(0.5)
    assert len(read_log(log)) == before
    after = np.array(sim.state(client.session, PREFIX, None, arm="ros_topic").positions)
    np.testing.assert_allclose(after, here, atol=HELD_TOL_RAD)


def _execute_then_stop(client, arm: str):
    plan = client.plan(PAPER_GOAL_M, c=0, start=sim.state(client.session, PREFIX, None, arm=arm).positions)
    box = {}
    runner = threading.Thread(target=lambda: box.update(report=sim.execute(client.session, PREFIX, None, plan, arm=arm)))
    runner.start()
    time.sleep(STOP_AFTER_S)
    assert sim.state(client.session, PREFIX, None, arm=arm).moving
    with pytest.raises(InvalidArgument) as busy:             # one motion at a time, as the simulator
        sim.execute(client.session, PREFIX, None, plan, arm=arm)
    assert busy.value.field == "state"
    stopped = sim.stop(client.session, PREFIX, None, arm=arm)
    runner.join(timeout=30)
    held = [np.array(sim.state(client.session, PREFIX, None, arm=arm).positions) for _ in range(2) if not time.sleep(0.3)]
    return plan, box["report"], stopped, held


def test_topic_stop_sends_the_empty_trajectory(client, graph):
    log = graph[2]
    before = len(read_log(log))
    plan, report, stopped, held = _execute_then_stop(client, "ros_topic")
    entries = read_log(log)[before:]
    assert [e["kind"] for e in entries] == ["topic", "topic"] and entries[1]["points"] == []
    assert_received_exactly(entries[0], plan)
    assert stopped["stopped"] is True and report.status == "cancelled" and report.cancelled
    assert report.executed_s < plan.duration_s
    np.testing.assert_allclose(held[0], held[1], atol=HELD_TOL_RAD)


def test_action_interface_executes_exactly_the_plan_and_stops(client, graph):
    log = graph[2]
    before = len(read_log(log))
    plan, report = sim.plan_and_execute(client, PAPER_GOAL_M, 1, robot=None, arm="ros_action")
    entries = read_log(log)[before:]
    assert [e["kind"] for e in entries] == ["goal"] and entries[0]["attachment"]
    assert_received_exactly(entries[0], plan)
    assert report.status == "completed" and report.success and report.action_status == "succeeded"
    assert report.goal_id == entries[0]["goal_id"] and report.error_code == 0

    plan, report, stopped, held = _execute_then_stop(client, "ros_action")
    entries = read_log(log)[before + 1:]
    assert [e["kind"] for e in entries] == ["goal", "cancel"]
    assert entries[1]["goal_id"] == "00" * 16 and entries[1]["canceling"] == [entries[0]["goal_id"]]
    assert stopped["stopped"] is True and report.status == "cancelled"
    np.testing.assert_allclose(held[0], held[1], atol=HELD_TOL_RAD)


def test_a_stale_joint_state_is_an_error_and_refuses_execute(client, graph):
    log = graph[2]
    plan = client.plan(PAPER_GOAL_M, c=1, start=sim.state(client.session, PREFIX, None, arm="ros_topic").positions)
    for r in client.session.get("standin/pause_states", payload=b"2.0", timeout=5):
        assert r.ok is not None
    time.sleep(STATE_STALE_S + 0.4)
    before = len(read_log(log))
    with pytest.raises(InternalError, match=r"is \d\.\d\d s old \(stale after 0.5 s\)") as info:
        sim.state(client.session, PREFIX, None, arm="ros_topic")
    assert info.value.field == "state"
    with pytest.raises(InternalError, match="stale after"):
        sim.execute(client.session, PREFIX, None, plan, arm="ros_topic")
    assert len(read_log(log)) == before
    sim.wait_for_sim(client.session, PREFIX, None, arm="ros_topic", timeout=10)      # answers again once states flow


def test_atp_plan_execute_arm_on_the_command_line(client, graph):
    arm_port, service_port, _ = graph
    out = subprocess.run([sys.executable, "-m", "atp_client.cli", "plan", "--goal", "0,-0.7,0.2", "--c", "0",
                          "--execute", "--arm", "ros_topic", "--prefix", PREFIX, "--no-multicast-scouting",
                          "--connect", endpoint(arm_port), "--connect", endpoint(service_port), "--timeout", "30"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "executed on arm ros_topic (topic interface): completed" in out.stdout


# --- the DDS bridge's key layout ---------------------------------------------------------------------
@pytest.fixture(scope="module")
def dds_graph(graph, tmp_path_factory):
    log = tmp_path_factory.mktemp("ros2dds") / "controller.jsonl"
    port = free_port()
    with standin_process(port, log, layout="ros2dds"), bridge_process(port, "ros_dds", keys="ros2dds"):
        with zenoh.open(client_config(endpoint(port))) as s:
            sim.wait_for_sim(s, PREFIX, None, arm="ros_dds")
            yield s, log


def test_ros2dds_layout_executes_on_plain_keys(client, dds_graph):
    session, log = dds_graph
    here = sim.state(session, PREFIX, None, arm="ros_dds").positions
    plan = client.plan(PAPER_GOAL_M, c=1, start=here)
    report = sim.execute(session, PREFIX, None, plan, arm="ros_dds")
    entries = read_log(log)
    assert [e["kind"] for e in entries] == ["topic"] and not entries[0]["attachment"]
    assert_received_exactly(entries[0], plan)
    assert report.status == "completed" and report.success
    # no rmw_zenoh tokens on this layout: the DDS side of the bridge is the graph
    assert live_tokens(session, "@ros2_lv/**", want=1, timeout_s=1.0) == []

"""atp follow / Client.follow with real processes on loopback (a service, a real-time simulator): goals put on
a key while the arm moves are replanned from its reference and taken over without stopping; latest wins
under a flood; a goal the service refuses leaves the motion running and is reported."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import zenoh

from atp_client import Client, sim
from atp_sim.config import EXECUTION_GOAL_TOLERANCE_M
from atp_sim.launch import client_config, endpoint, free_port, service_process, sim_process

ROBOT = "lwr4"
PREFIX = "atpfollow"
START = np.array([0.0, -0.7, 0.2])
MOVE = np.array([0.1, 0.0, 0.0])          # the goal moves 10 cm along x


@pytest.fixture(scope="module")
def ports():
    service, arm = free_port(), free_port()
    with service_process(service, "model_store", prefix=PREFIX), sim_process(arm, ROBOT, fast=False, prefix=PREFIX):
        yield service, arm


@pytest.fixture(scope="module")
def client(ports):
    with Client(connect=[endpoint(p) for p in ports], multicast_scouting=False, prefix=PREFIX, timeout_s=20) as c:
        c.wait_for_service(30)
        sim.wait_for_sim(c.session, PREFIX, None, arm=ROBOT)
        c.plan(START.tolist(), c=1)                           # the service has loaded and warmed its model
        yield c


def wait_for(cond, timeout=15.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.02)
    return False


def settle(client):
    """Wait for the arm to rest (its last motion ended)."""
    assert wait_for(lambda: not sim.state(client.session, PREFIX, None, arm=ROBOT).moving, 20.0)


def test_a_moving_goal_is_followed_to_its_end(client):
    settle(client)
    sim.reset(client.session, PREFIX, ROBOT)
    key = f"{PREFIX}/test/goal/moving"
    pub = client.session.declare_publisher(key)
    with client.follow(key, arm=ROBOT, c=1) as follower:
        pub.put(json.dumps({"goal": START.tolist()}))
        assert wait_for(lambda: sim.state(client.session, PREFIX, None, arm=ROBOT).moving)
        time.sleep(1.0)
        for k in range(1, 31):                               # 1.5 s at 20 Hz
            pub.put(json.dumps({"goal": (START + MOVE * k / 30).tolist()}))
            time.sleep(0.05)
        time.sleep(0.3)
        settle(client)
    pub.undeclare()
    taken = [e for e in follower.events if e.outcome == "taken"]
    assert len(taken) >= 5 and not [e for e in follower.events if e.outcome != "taken"], [e.message for e in follower.events if e.outcome != "taken"]
    assert taken[-1].goal == pytest.approx((START + MOVE).tolist())
    hand = np.asarray(sim.state(client.session, PREFIX, None, arm=ROBOT).ee_position_m)
    assert np.linalg.norm(hand - (START + MOVE)) < EXECUTION_GOAL_TOLERANCE_M


def test_a_flood_of_goals_keeps_one_slot(client):
    """1 kHz of goals for 1 s: the follower plans the latest each time, far fewer plans than messages, and
    ends on the last goal."""
    settle(client)
    sim.reset(client.session, PREFIX, ROBOT)
    key = f"{PREFIX}/test/goal/flood"
    pub = client.session.declare_publisher(key)
    with client.follow(key, arm=ROBOT, c=0, min_interval_s=0.02) as follower:
        t_end = time.monotonic() + 1.0
        k = 0
        while time.monotonic() < t_end:
            pub.put(json.dumps({"goal": (START + MOVE * (k % 100) / 100).tolist()}))
            k += 1
            time.sleep(0.001)
        last = (START + MOVE * ((k - 1) % 100) / 100).tolist()
        pub.put(json.dumps({"goal": last}))
        assert wait_for(lambda: follower.events and follower.events[-1].goal == pytest.approx(last), 5.0)
        settle(client)
    pub.undeclare()
    assert k > 300 and len(follower.events) < k / 5
    assert follower.events[-1].outcome == "taken"


def test_a_refused_goal_leaves_the_motion_running(client):
    settle(client)
    sim.reset(client.session, PREFIX, ROBOT)
    key = f"{PREFIX}/test/goal/refused"
    pub = client.session.declare_publisher(key)
    with client.follow(key, arm=ROBOT, c=1) as follower:
        pub.put(json.dumps({"goal": START.tolist()}))
        assert wait_for(lambda: sim.state(client.session, PREFIX, None, arm=ROBOT).moving)
        time.sleep(0.5)
        moving_id = sim.state(client.session, PREFIX, None, arm=ROBOT).motion_id
        pub.put(json.dumps({"goal": [0.0, -0.7, 3.0]}))          # out of the model's region: unreachable_goal
        pub.put(b"not json")                                     # ignored, counted
        assert wait_for(lambda: len(follower.events) >= 2, 5.0)
        st = sim.state(client.session, PREFIX, None, arm=ROBOT)
        assert st.moving and st.motion_id == moving_id
        settle(client)
    pub.undeclare()
    assert follower.events[1].outcome == "refused" and "unreachable_goal" in follower.events[1].message
    assert follower.ignored_messages == 1
    hand = np.asarray(sim.state(client.session, PREFIX, None, arm=ROBOT).ee_position_m)
    assert np.linalg.norm(hand - START) < EXECUTION_GOAL_TOLERANCE_M


def test_the_cli_prints_a_line_a_replan(client, ports):
    settle(client)
    sim.reset(client.session, PREFIX, ROBOT)
    key = f"{PREFIX}/test/goal/cli"
    argv = [sys.executable, "-m", "atp_client.cli", "follow", "--arm", ROBOT, "--goal-key", key, "--c", "1",
            "--prefix", PREFIX, "--no-multicast-scouting", "--for-s", "4", *sum((["--connect", endpoint(p)] for p in ports), [])]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        time.sleep(2.0)                                          # its session is up and subscribed
        for k in range(3):
            client.session.put(key, json.dumps({"goal": (START + MOVE * k / 2).tolist()}))
            time.sleep(0.3)
        out, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    lines = [ln for ln in out.splitlines() if ln.startswith("goal ")]
    assert proc.returncode == 0, err
    assert len(lines) == 3 and all("taken" in ln and " ms " in ln for ln in lines), out
    settle(client)

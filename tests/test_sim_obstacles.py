"""Scenes in the simulator, as real processes on loopback (`atp-service up`, `atp-sim up --scene shelf`):
one put on atp/scene/shelf reaches both; the plan made against it (and the cell's table, bottle and bag,
named in the request: the planner answers for what it is told of) executes with no contacts, the plan
that ignored it shows them; the paper's objects are collision bodies the demonstrated motions do not
touch, and a grasp target's collision can be excluded by name; pictures draw the scene."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
import zenoh

from atp.robot.spheres import arm_spheres
from atp.constants import PAPER_GOAL_M
from atp.robot.kinematics import get_robot
from atp_client import sim
from atp_client.errors import InvalidArgument
from atp_sim.launch import client_config, endpoint, free_port, service_process, sim_process
from atp_sim.world import PAPER_OBJECTS

ROBOT = "lwr4"
PREFIX = "atpscene"
SCENE = "shelf"


@pytest.fixture(scope="module")
def session():
    sport, aport = free_port(), free_port()
    with service_process(sport, "model_store", prefix=PREFIX), \
            sim_process(aport, ROBOT, fast=True, prefix=PREFIX, extra=["--scene", SCENE]):
        with zenoh.open(client_config(endpoint(sport), endpoint(aport))) as s:
            sim.wait_for_sim(s, PREFIX, ROBOT)
            yield s


def plan(session, body: dict) -> dict:
    end = time.monotonic() + 30
    while time.monotonic() < end:
        for r in session.get(f"{PREFIX}/plan", payload=json.dumps(body).encode(), timeout=30.0):
            if r.ok is not None:
                return json.loads(r.ok.payload.to_bytes())
            err = json.loads(r.err.payload.to_bytes())
            if err["field"] != "scene":              # the put may not have reached the service yet
                raise AssertionError(err)
        time.sleep(0.2)
    raise AssertionError("no plan")


def ball_on(positions, t=30, sphere=20, radius=0.05) -> dict:
    robot = get_robot(ROBOT)
    c = arm_spheres(robot).world_centers(robot.chain.joint_transforms(np.asarray(positions)[t][None]))[0, sphere]
    return {"shape": "sphere", "center": (c + [0.02, -0.01, 0.015]).tolist(), "radius": radius, "name": "ball"}


def test_the_demonstrated_motions_do_not_touch_the_table_bottle_or_bag(session):
    for c in range(2):
        sim.reset(session, PREFIX, ROBOT)
        report = sim.execute(session, PREFIX, ROBOT, plan(session, {"goal": list(PAPER_GOAL_M), "c": c}))
        assert report.success and report.contacts == []
        assert {"table", "bottle", "bag"} <= set(report.scene_bodies)


def test_scene_plan_is_contact_free_and_the_ignoring_plan_is_not(session):
    free = plan(session, {"goal": list(PAPER_GOAL_M), "c": 1})
    session.put(f"{PREFIX}/scene/{SCENE}", json.dumps({"obstacles": [ball_on(free["positions"])]}).encode())
    # the planner is told of every body the simulator checks: the ball by the scene, the cell's table, bottle
    # and bag (the simulator's own) with the request, as a user names the fixed objects of a cell
    cell = [o.to_dict() for o in PAPER_OBJECTS]
    avoiding = plan(session, {"goal": list(PAPER_GOAL_M), "c": 1, "scene": SCENE, "constraints": {"obstacles": cell}})
    assert avoiding["scenes"][0]["name"] == SCENE and avoiding["min_clearance_m"] >= 0.01
    end = time.monotonic() + 10
    while "ball" not in sim.scene(session, PREFIX, ROBOT)["bodies"] and time.monotonic() < end:
        time.sleep(0.1)
    # the simulator took the put as a collision body
    sim.reset(session, PREFIX, ROBOT)
    report = sim.execute(session, PREFIX, ROBOT, avoiding)
    assert "ball" in report.scene_bodies
    assert report.contacts == [] and report.success
    sim.reset(session, PREFIX, ROBOT)
    report = sim.execute(session, PREFIX, ROBOT, free)
    assert report.contacts and {c.body for c in report.contacts} == {"ball"}
    assert all(c.depth_m >= 0 and c.end_s >= c.time_s for c in report.contacts)


def test_grasp_target_excluded_by_name(session):
    # a box standing at the goal: the hand reaches into it; excluded by name, it reports no contact
    target = {"shape": "box", "center": [0.0, -0.7, 0.17], "half_extents": [0.03, 0.03, 0.05], "name": "target"}
    out = sim.scene(session, PREFIX, ROBOT, [target], exclude=["target"])
    assert "target" in out["bodies"] and out["excluded"] == ["target"]
    sim.reset(session, PREFIX, ROBOT)
    report = sim.execute(session, PREFIX, ROBOT, plan(session, {"goal": list(PAPER_GOAL_M), "c": 1}))
    assert report.contacts == [] and report.excluded == ["target"]
    with pytest.raises(InvalidArgument) as e:
        sim.scene(session, PREFIX, ROBOT, [target], exclude=["nothing"])
    assert e.value.field == "exclude"
    with pytest.raises(InvalidArgument) as e:
        sim.scene(session, PREFIX, ROBOT, [{"shape": "sphere", "center": [0, 0, 0], "radius": 0}])
    assert e.value.field == "obstacles.0.radius"
    sim.scene(session, PREFIX, ROBOT, [])


def test_pictures_draw_the_scene(session):
    free = plan(session, {"goal": list(PAPER_GOAL_M), "c": 1})
    sim.scene(session, PREFIX, ROBOT, [])
    bare = sim.render(session, PREFIX, ROBOT, free)
    sim.scene(session, PREFIX, ROBOT, [ball_on(free["positions"], radius=0.1)])
    with_ball = sim.render(session, PREFIX, ROBOT, free)
    assert bare[:8] == with_ball[:8] == b"\x89PNG\r\n\x1a\n" and bare != with_ball
    sim.scene(session, PREFIX, ROBOT, [])

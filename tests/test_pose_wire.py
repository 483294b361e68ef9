"""Pose goals on the wire (contract v1, additive): a real service on loopback queried with nothing of ours
but zenoh and JSON; the Python client and the CLI's selector forms; typed refusals by field."""

from __future__ import annotations

import json

import numpy as np
import pybullet as p
import pytest
import zenoh

from atp.robot.orientation import rotation_angle
from test_service_support import running_service, zenoh_config

GOAL = [0.0, -0.7, 0.2]
# a side grasp's orientation, the hand turned 20 degrees from the bundled model's decoded c = 1 grasp
QUATERNION = [0.1, 0.7, -0.1, 0.7]


@pytest.fixture(scope="module")
def service(tmp_path_factory):
    with running_service(tmp_path_factory.mktemp("svc"), instance_id="pose") as svc:
        yield svc


@pytest.fixture(scope="module")
def session(service):
    with zenoh.open(zenoh_config(connect=[service.endpoint])) as s:
        yield s


def replies(session, selector, body=None):
    out = []
    payload = None if body is None else json.dumps(body)
    for r in session.get(selector, payload=payload, encoding="application/json" if body is not None else None,
                         timeout=20.0, consolidation=zenoh.ConsolidationMode.NONE):
        if r.ok is not None:
            out.append(("ok", json.loads(r.ok.payload.to_bytes())))
        else:
            out.append(("err", json.loads(r.err.payload.to_bytes())))
    return out


def hand_rotation(positions) -> np.ndarray:
    from atp.robot.kinematics import get_robot
    return get_robot("lwr4").fk_pose(np.asarray(positions)[-1])[:3, :3]


def test_a_quaternion_goal_by_json_payload(session):
    body = {"goal": GOAL, "c": 1, "constraints": {"goal_orientation": {"quaternion": QUATERNION}}}
    (kind, plan), = replies(session, "atp/plan", body)
    assert kind == "ok", plan
    want = np.array(p.getMatrixFromQuaternion(list(np.array(QUATERNION) / np.linalg.norm(QUATERNION)))).reshape(3, 3)
    got = rotation_angle(hand_rotation(plan["positions"]), want)
    assert got < 1e-3 and plan["goal_orientation_error_rad"] == pytest.approx(got, abs=1e-7)   # PyBullet: float32
    assert plan["raw_goal_orientation_error_rad"] > 0.01 and plan["goal_error_m"] < 1e-4


def test_selector_forms(session):
    (kind, plan), = replies(session, "atp/plan?goal=0,-0.7,0.2;c=0;goal_axis=0,0,1;goal_direction=0,0,-1;"
                                     "orientation_tolerance_rad=0.005")
    assert kind == "ok", plan
    assert hand_rotation(plan["positions"])[2, 2] < -np.cos(0.005)
    (kind, plan), = replies(session, "atp/plan?goal=0,-0.7,0.2;c=1;goal_rpy=0,1.5708,0")
    assert kind == "ok" and plan["goal_orientation_error_rad"] < 1e-3, plan
    (kind, plan), = replies(session, "atp/plan?goal=0,-0.7,0.2;c=1")
    assert plan["goal_orientation_error_rad"] is None and plan["raw_goal_orientation_error_rad"] is None


def test_a_z_sweep_stream_keeps_the_grasp(session):
    body = {"goal": GOAL, "c": 1, "constraints": {"goal_orientation": {"quaternion": QUATERNION}},
            "stream": {"z_sweep": {"channel": 1, "values": [-2, -1, 0, 1, 2]}}}
    out = replies(session, "atp/plan", body)
    assert [k for k, _ in out] == ["ok"] * 5
    assert max(plan["goal_orientation_error_rad"] for _, plan in out) < 1e-3


@pytest.mark.parametrize("constraints, field", [
    ({"goal_orientation": {"quaternion": [0, 0, 0, 0]}}, "constraints.goal_orientation.quaternion"),
    ({"goal_orientation": {"quaternion": [0, 0, 1]}}, "constraints.goal_orientation.quaternion"),
    ({"goal_orientation": {"quaternion": [0, 0, 0, 1], "rpy": [0, 0, 0]}}, "constraints.goal_orientation"),
    ({"goal_orientation": {"rpy": [0, 0, 0], "tolerance_rad": -1}}, "constraints.goal_orientation.tolerance_rad"),
    ({"goal_axis": {"axis": [0, 0, 0], "direction": [0, 0, 1]}}, "constraints.goal_axis.axis"),
    ({"goal_axis": {"axis": [0, 0, 1], "direction": [0, 0, 0]}}, "constraints.goal_axis.direction"),
    ({"goal_orientation": {"rpy": [0, 0, 0]}, "goal_axis": {"axis": [0, 0, 1], "direction": [0, 0, 1]}},
     "constraints.goal_axis"),
    ({"hold_orientation": True, "goal_orientation": {"rpy": [0, 0, 0]}}, "constraints.hold_orientation"),
])
def test_bad_orientations_are_typed_errors_by_field(session, constraints, field):
    (kind, err), = replies(session, "atp/plan", {"goal": GOAL, "c": 1, "constraints": constraints})
    assert kind == "err" and err["code"] == "invalid_argument" and err["field"] == field, err
    (kind, _), = replies(session, "atp/plan", {"goal": GOAL, "c": 1})      # the service keeps serving
    assert kind == "ok"


def test_an_unreachable_pose_names_its_field(session):
    body = {"goal": [0.0, -0.75, 0.0], "c": 0, "constraints": {"goal_axis": {"axis": [0, 0, 1], "direction": [0, 1, 0]}}}
    (kind, err), = replies(session, "atp/plan", body)
    assert kind == "err" and err["code"] == "infeasible_constraints" and err["field"] == "constraints.goal_axis", err
    assert "rad" in err["message"]


def test_the_python_client_and_the_cli(service, tmp_path):
    import subprocess
    import sys

    from atp_client import Client

    with Client(connect=[service.endpoint], multicast_scouting=False) as client:
        plan = client.plan(GOAL, c=1, goal_orientation={"quaternion": QUATERNION, "tolerance_rad": 0.002})
        assert plan.goal_orientation_error_rad < 0.002 and "orientation" in plan.summary()
        plan = client.plan(GOAL, c=0, goal_axis={"axis": [0, 0, 1], "direction": [0, 0, -1]})
        assert plan.goal_orientation_error_rad < 0.01
    out = subprocess.run([sys.executable, "-m", "atp_client.cli", "plan", "--connect", service.endpoint,
                          "--no-multicast-scouting", "--goal", "0,-0.7,0.2", "--c", "1", "--goal-rpy", "0,1.5708,0",
                          "--json"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["goal_orientation_error_rad"] < 1e-3

"""The whole path on two arms the project does not ship (issue 8): pybullet_data's Franka Panda (tip
`panda_hand`, fingers off the chain) and the 6-joint xArm 6 (a `world` root link, package:// meshes,
its tip found by itself). For each: demonstrations taught in the test, `atp-train --robot URDF`,
`atp-service up --model-store`, plans near the demonstrations' goal checked with PyBullet's FK of the
original URDF, executed on `atp-sim up` (from the URDF for one arm, from the model store for the other).
"""

from __future__ import annotations

import json

import numpy as np
import pybullet as p
import pytest

from atp.cli.train import main as atp_train
from atp.constants import GOAL_TOLERANCE_M
from atp.learn.demos import Demonstrations, save_demonstrations
from atp.robot.kinematics import resolve_robot
from atp.store import load_model
from atp_client import sim
from atp_client.client import Client
from atp_client.errors import UnreachableGoal
from atp_sim.config import EXECUTION_GOAL_TOLERANCE_M
from atp_sim.launch import endpoint, free_port, service_process, sim_process
from atp_sim.tasks import EXAMPLE_ARMS, grasp_demonstrations

PREFIX = "atparms"
EPOCHS, SAMPLES = 40, 1000           # a short training: the projection, not the decoder, lands on the goal
NEAR_GOAL_OFFSET_M = np.array([0.02, -0.015, 0.01])
# The xArm's demonstrations are taught at 80 waypoints and trained at the default 50: resampled.
TAUGHT_WAYPOINTS = {"panda": 50, "xarm6": 80}


def bullet_fk(urdf, joint_names, ee_link, q) -> np.ndarray:
    """End-effector position (3,) m of the ORIGINAL URDF at joints q (D,), by PyBullet: independent of
    our parse and of the model's copy."""
    cid = p.connect(p.DIRECT)
    try:
        body = p.loadURDF(str(urdf), useFixedBase=True, physicsClientId=cid)
        idx, ee = {}, None
        for j in range(p.getNumJoints(body, physicsClientId=cid)):
            info = p.getJointInfo(body, j, physicsClientId=cid)
            idx[info[1].decode()] = j
            if info[12].decode() == ee_link:
                ee = j
        for n, v in zip(joint_names, q):
            p.resetJointState(body, idx[n], float(v), physicsClientId=cid)
        return np.array(p.getLinkState(body, ee, computeForwardKinematics=True, physicsClientId=cid)[4])
    finally:
        p.disconnect(cid)


@pytest.fixture(scope="module", params=sorted(EXAMPLE_ARMS))
def arm(request, tmp_path_factory):
    """Teach, train into a fresh store, serve it and run a simulator for the arm."""
    name = request.param
    spec = EXAMPLE_ARMS[name]
    urdf = spec.urdf_path()
    robot = resolve_robot(str(urdf), ee_link=spec.ee_link, home=spec.home)
    positions, labels, goal = grasp_demonstrations(robot, TAUGHT_WAYPOINTS[name])
    root = tmp_path_factory.mktemp(name)
    demos_file = root / f"{name}_demos.npz"
    save_demonstrations(demos_file, Demonstrations(robot=robot.name, joint_names=robot.joint_names,
                                                   positions=positions, labels=labels))
    store = root / "store"
    argv = [str(demos_file), "--robot", str(urdf), "--store", str(store), "--name", name, "--epochs", str(EPOCHS),
            "--samples", str(SAMPLES), "--seed", "0", "--quiet", "--no-pictures"]
    if spec.ee_link:
        argv += ["--ee-link", spec.ee_link]
    assert atp_train(argv) == 0
    loaded = load_model(store, name)
    service_port, sim_port = free_port(), free_port()
    if name == "panda":
        sim_args = ["--ee-link", spec.ee_link, "--home", ",".join(map(str, spec.home))]
        sim_proc = sim_process(sim_port, str(urdf), fast=True, prefix=PREFIX, extra=sim_args)
    else:
        sim_proc = sim_process(sim_port, None, fast=True, prefix=PREFIX,
                               extra=["--model-store", str(store), "--model", name])
    with service_process(service_port, store, prefix=PREFIX), sim_proc:
        with Client(connect=[endpoint(service_port), endpoint(sim_port)], multicast_scouting=False, prefix=PREFIX,
                    timeout_s=30.0) as client:
            client.wait_for_service(timeout_s=60.0)
            sim.wait_for_sim(client.session, PREFIX, robot.name)
            yield {"name": name, "robot": robot, "urdf": urdf, "goal": goal, "loaded": loaded, "client": client,
                   "demos": positions, "store": store}


def test_model_carries_its_robot_home_and_region(arm):
    loaded, robot = arm["loaded"], arm["robot"]
    m = loaded.manifest
    assert m["robot"] == robot.name and tuple(m["joint_names"]) == robot.joint_names
    assert loaded.robot.urdf_path.is_relative_to(loaded.path)                  # its own copy
    assert loaded.robot.ee_link == robot.ee_link and loaded.robot.dof == len(EXAMPLE_ARMS[arm["name"]].home)
    np.testing.assert_allclose(m["home"], arm["demos"][:, 0].mean(0), atol=1e-9)
    assert m["num_waypoints"] == 50 and m["demonstrations"]["source_waypoints"] == [TAUGHT_WAYPOINTS[arm["name"]]]
    box = np.array(m["goal_region"]["box_m"])
    assert np.all(box[:, 0] <= arm["goal"]) and np.all(arm["goal"] <= box[:, 1])
    q = np.random.default_rng(0).uniform(robot.lower, robot.upper, size=(8, robot.dof))
    np.testing.assert_allclose(loaded.robot.fk(q), robot.fk(q), atol=1e-12)


def test_plans_land_on_goals_near_the_demonstrations(arm):
    client, loaded = arm["client"], arm["loaded"]
    goal = arm["goal"] + NEAR_GOAL_OFFSET_M
    for c in sorted(set(loaded.manifest["demo_codes"])):
        plan = client.plan(goal, c=c)
        assert plan.goal_error_m < GOAL_TOLERANCE_M
        assert list(plan.joint_names) == list(arm["robot"].joint_names)
        ee = bullet_fk(arm["urdf"], plan.joint_names, arm["robot"].ee_link, plan.positions[-1])
        assert np.linalg.norm(ee - goal) < GOAL_TOLERANCE_M
        np.testing.assert_allclose(plan.positions[0], loaded.manifest["home"], atol=1e-9)   # starts at home


def test_plans_execute_on_the_simulated_arm(arm):
    client, name = arm["client"], arm["robot"].name
    goal = arm["goal"] + NEAR_GOAL_OFFSET_M
    sim.reset(client.session, PREFIX, name)
    plan, report = sim.plan_and_execute(client, goal, c=int(arm["loaded"].manifest["demo_codes"][0]), robot=name)
    assert report.status == "completed"
    assert report.final_goal_error_m < EXECUTION_GOAL_TOLERANCE_M
    state = sim.state(client.session, PREFIX, name)
    assert np.linalg.norm(np.array(state.ee_position_m) - goal) < EXECUTION_GOAL_TOLERANCE_M


def test_goals_outside_the_models_region_are_refused_with_the_region(arm):
    region = arm["loaded"].manifest["goal_region"]
    far = np.array(region["box_m"])[:, 1] + 0.5
    with pytest.raises(UnreachableGoal, match=r"nearest training goal .* box"):
        arm["client"].plan(far, c=0)
    models = arm["client"].models()["models"]
    assert models[0]["goal_region"]["box_m"] == region["box_m"]
    assert json.dumps(models[0]["home"]) == json.dumps(arm["loaded"].manifest["home"])

"""A model trained from a URDF the project does not ship (pybullet_data's xArm 6: a `world` root link,
package:// meshes rewritten into the model's own robot folder, 6 joints) on the page: its robot files
and meshes come from the service, its goal region and demonstrations are drawn, the page's hand path of
a plan lands on the goal, and the plan executes on `atp-sim up --model-store` from the page."""

from __future__ import annotations


import numpy as np
import pytest

from atp.cli.train import main as atp_train
from atp.learn.demos import Demonstrations, save_demonstrations
from atp.robot.kinematics import resolve_robot
from atp_sim.launch import endpoint, free_port, service_process, sim_process
from atp_sim.tasks import EXAMPLE_ARMS, grasp_demonstrations
from ui_support import running_page, wait

ARM = "xarm6"
EPOCHS, SAMPLES = 40, 1000         # as tests/test_own_arms.py: a short training; the projection lands plans on the goal
HAND_PATH_TOLERANCE_M = 1e-4
NEAR_GOAL_OFFSET_M = np.array([0.02, -0.015, 0.01])      # as tests/test_own_arms.py       # the page's FK of the model's URDF copy vs the goal the plan reached


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    spec = EXAMPLE_ARMS[ARM]
    robot = resolve_robot(str(spec.urdf_path()), ee_link=spec.ee_link, home=spec.home)
    positions, labels, goal = grasp_demonstrations(robot, 50)
    root = tmp_path_factory.mktemp(ARM)
    demos = root / "demos.npz"
    save_demonstrations(demos, Demonstrations(robot=robot.name, joint_names=robot.joint_names,
                                              positions=positions, labels=labels))
    store = root / "store"
    assert atp_train([str(demos), "--robot", str(spec.urdf_path()), "--store", str(store), "--name", ARM,
                      "--epochs", str(EPOCHS), "--samples", str(SAMPLES), "--seed", "0", "--quiet",
                      "--no-pictures"]) == 0
    return store, goal, robot


@pytest.fixture(scope="module")
def page(trained):
    store = trained[0]
    svc_port, sim_port = free_port(), free_port()
    with service_process(svc_port, store), \
            sim_process(sim_port, None, fast=True, extra=["--model-store", str(store), "--model", ARM]), \
            running_page(endpoint(svc_port), endpoint(sim_port)) as p:
        yield p


def test_the_models_robot_comes_from_its_own_folder_with_meshes(page, trained):
    store, _, robot = trained
    detail = page.view.detail
    files = [f["path"] for f in detail["robot"]["files"]]
    assert detail["robot"]["urdf"].startswith("robot/") and detail["robot"]["missing"] == []
    assert any(f.startswith("robot/meshes/") for f in files)
    assert len(page.view.robot.urdf.scene.geometry) >= 6              # the xArm's link meshes
    assert page.view.robot.joint_names == robot.joint_names and len(robot.joint_names) == 6
    assert "goal_region" in detail["manifest"]
    assert np.allclose(page.view.region_box, detail["manifest"]["goal_region"]["box_m"])
    assert len(page.view.demos) == 4 and "goal region: the model's own" in page.model_info.content


def test_the_page_plans_at_the_demonstrated_goal_and_draws_its_hand_path(page, trained):
    _, goal, _ = trained
    assert [f.value for f in page.goal_fields] == pytest.approx(goal, abs=1e-3)    # the demos' goal
    plan = page.plan
    assert plan.goal_error_m < 1e-3
    hand = page.view.robot.hand_path(plan.positions)
    assert np.linalg.norm(hand[-1] - plan.goal) < plan.goal_error_m + HAND_PATH_TOLERANCE_M


def test_execute_from_the_page_on_the_models_simulator(page):
    wait(lambda: page.view.robot.name in page._sims and not page.execute_btn.disabled, 30.0)
    page._on_execute()                                 # what the button's click calls
    wait(lambda: page._sim_result is not None, 60.0)
    state, text = page._sim_result
    assert state == "done", text
    assert 'data-status="completed"' in text
    final = float(text.split('data-final-goal-error-m="')[1].split('"')[0])
    assert final < 0.005

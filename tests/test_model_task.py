"""A model's task comes from its data (issue 8): home = the demonstrations' common start, the goal region
= where the augmented training goals went, T = --waypoints with demonstrations of any length resampled,
columns matched by joint name; the model version is self-contained (its URDF and meshes, checked by
sha256); models stored before all this keep loading with the paper's box as their region."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import numpy as np
import pytest

from atp.cli.train import main as atp_train
from atp.learn.demos import Demonstrations, common_start, load_demonstrations, resample, save_demonstrations
from atp.errors import DemonstrationFileError, InvalidArgumentError, ModelStoreError, UnreachableGoalError
from atp.robot.kinematics import resolve_robot
from atp.plan.planner import Planner, PlanRequest
from atp.learn.region import legacy_region, region_from_goals
from atp.store import load_model, model_robot
from atp_sim.tasks import EXAMPLE_ARMS, grasp_demonstrations

PAPER_DEMOS = "model_store/demos/paper_grasps_lwr4.npz"
QUICK = ["--epochs", "3", "--samples", "300", "--quiet", "--no-pictures"]


@pytest.fixture(scope="module")
def xarm():
    spec = EXAMPLE_ARMS["xarm6"]
    return spec, resolve_robot(str(spec.urdf_path()), home=spec.home)


@pytest.fixture(scope="module")
def xarm_demos(xarm):
    _, robot = xarm
    positions, labels, goal = grasp_demonstrations(robot, 50)
    return positions, labels, goal


def test_resample_keeps_ends_limits_and_shape(lwr4):
    demo = load_demonstrations(PAPER_DEMOS, lwr4).positions[0]
    for t in (7, 50, 120):
        out = resample(demo, t)
        assert out.shape == (t, 7)
        np.testing.assert_allclose(out[[0, -1]], demo[[0, -1]], atol=0)
        assert lwr4.within_limits(out).all()
        # PCHIP never leaves the range of the two waypoints it lies between (no overshoot).
        assert out.max() <= demo.max() + 1e-12 and out.min() >= demo.min() - 1e-12
    back = resample(resample(demo, 200), 50)
    assert np.abs(back - demo).max() < 5e-3


def test_demonstrations_of_any_length_are_resampled_to_the_models_T(tmp_path, lwr4):
    demos = load_demonstrations(PAPER_DEMOS, lwr4).positions
    doc = {"robot": "lwr4", "joint_names": list(lwr4.joint_names),
           "demonstrations": [{"label": f"d{i}", "positions": resample(d, n).tolist()}
                              for i, (d, n) in enumerate(zip(demos, (30, 50, 75, 120)))]}
    path = tmp_path / "ragged.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(DemonstrationFileError, match=r"different lengths \[30, 50, 75, 120\]"):
        load_demonstrations(path, lwr4)
    out = load_demonstrations(path, lwr4, num_waypoints=40)
    assert out.positions.shape == (4, 40, 7) and out.source_lengths == (30, 50, 75, 120)


def test_columns_are_matched_by_joint_name(tmp_path, lwr4):
    demos = load_demonstrations(PAPER_DEMOS, lwr4)
    names = list(lwr4.joint_names)
    # A recording with the joints in another order and a gripper column: reordered, gripper dropped.
    order = [6, 0, 5, 1, 4, 2, 3]
    cols = np.concatenate([demos.positions[:, :, order], np.zeros((4, 50, 1))], axis=2)
    doc = {"joint_names": [names[i] for i in order] + ["gripper"],
           "demonstrations": [{"positions": c.tolist()} for c in cols]}
    path = tmp_path / "reordered.json"
    path.write_text(json.dumps(doc))
    np.testing.assert_allclose(load_demonstrations(path, lwr4).positions, demos.positions, atol=0)
    doc["joint_names"][0] = "A7"
    path.write_text(json.dumps(doc))
    with pytest.raises(DemonstrationFileError, match=r"missing \['lwr4_joint_7'\]; not in the chain: \['A7', 'gripper'\]"):
        load_demonstrations(path, lwr4)


def test_home_is_the_common_start_or_must_be_given(tmp_path, lwr4):
    demos = load_demonstrations(PAPER_DEMOS, lwr4)
    np.testing.assert_allclose(common_start(demos), demos.positions[0, 0], atol=1e-12)
    moved = demos.positions.copy()
    moved[2] += np.linspace(0, 1, 50)[::-1, None] * 0.2 * np.eye(7)[3]      # demo 2 starts 0.2 rad off on j4
    odd = Demonstrations("lwr4", demos.joint_names, moved, demos.labels)
    with pytest.raises(InvalidArgumentError, match=r"demonstration 2 \('bag_yaw_-45deg'\) starts 0.150 rad .* "
                                                   r"lwr4_joint_4.*--home"):
        common_start(odd)
    path = tmp_path / "odd.npz"
    save_demonstrations(path, odd)
    argv = [str(path), "--store", str(tmp_path / "s"), "--name", "odd", *QUICK]
    assert atp_train(argv) == 2
    home = ",".join(f"{v:.6f}" for v in demos.positions[0, 0])
    assert atp_train(argv + ["--home", home]) == 0
    loaded = load_model(tmp_path / "s", "odd")
    np.testing.assert_allclose(loaded.manifest["home"], demos.positions[0, 0], atol=1e-6)
    plan = Planner(loaded).plan_batch([PlanRequest(goal=(0.0, -0.7, 0.2), c=0)])[0]
    np.testing.assert_allclose(plan.positions[0], loaded.manifest["home"], atol=1e-12)


def test_region_from_goals_and_its_grid():
    rng = np.random.default_rng(0)
    goals = rng.normal([0.4, 0.0, 0.3], [0.05, 0.08, 0.04], size=(4000, 3))
    region = region_from_goals(goals, margin_m=0.05)
    lo, hi = np.percentile(goals, [2.5, 97.5], axis=0)
    np.testing.assert_allclose(region.box_m, np.stack([lo, hi], 1))
    assert len(region.points_m) == 512 and region.contains([0.4, 0.0, 0.3])
    assert not region.contains([0.4, 0.5, 0.3]) and region.distance_m([0.4, 0.5, 0.3]) > 0.2
    grid = region.grid()
    assert len(grid) >= 8 and np.all(region.distance_m(grid) <= 0.03)
    again = type(region).from_dict(json.loads(json.dumps(region.to_dict())))
    np.testing.assert_allclose(again.points_m, region.points_m, atol=1e-5)
    with pytest.raises(InvalidArgumentError, match="margin"):
        region_from_goals(goals, margin_m=0)


def test_planner_refuses_outside_the_models_own_region_and_plans_at_its_demonstrations(tmp_path, xarm, xarm_demos):
    spec, robot = xarm
    positions, labels, goal = xarm_demos
    path = tmp_path / "xarm.npz"
    save_demonstrations(path, Demonstrations(robot.name, robot.joint_names, positions, labels))
    assert atp_train([str(path), "--robot", str(spec.urdf_path()), "--store", str(tmp_path / "s"), "--name", "x",
                      *QUICK]) == 0
    planner = Planner(load_model(tmp_path / "s", "x"))
    # The paper's goal is nowhere near this arm's task: refused, naming the model's region.
    out = planner.plan_batch([PlanRequest(goal=(0.0, -0.7, 0.2), c=0), PlanRequest(goal=tuple(goal), c=0)])
    assert isinstance(out[0], UnreachableGoalError)
    assert "from the nearest training goal of model x/v1" in out[0].message and "box" in out[0].message
    assert out[1].goal_error_m < 1e-4


def test_model_is_self_contained_and_checked(tmp_path, xarm, xarm_demos):
    spec, robot = xarm
    src = tmp_path / "src"
    shutil.copytree(spec.urdf_path().parent, src)          # the URDF with its package:// meshes
    urdf = src / spec.urdf_path().name
    positions, labels, _ = xarm_demos
    demos_path = tmp_path / "d.npz"
    save_demonstrations(demos_path, Demonstrations(robot.name, robot.joint_names, positions, labels))
    store = tmp_path / "store"
    assert atp_train([str(demos_path), "--robot", str(urdf), "--store", str(store), "--name", "x", *QUICK]) == 0
    shutil.rmtree(src)                                       # the user's files are gone: the store suffices
    moved = tmp_path / "elsewhere"
    shutil.move(store, moved)
    loaded = load_model(moved, "x")
    assert loaded.robot.urdf_path.is_relative_to(moved / "x" / "v1" / "robot")
    files = loaded.manifest["robot_files"]["files"]
    assert any(f.endswith(".stl") for f in files) and any(f.endswith(".obj") for f in files)
    np.testing.assert_allclose(model_robot(moved, "x").fk(robot.home), robot.fk(robot.home), atol=1e-12)
    # A robot file changed after writing is refused, naming it.
    mesh = next(f for f in files if f.endswith(".obj"))
    with open(moved / "x" / "v1" / mesh, "a") as f:
        f.write("# edited\n")
    with pytest.raises(ModelStoreError, match=r"robot file .*\.obj does not match the manifest's sha256"):
        load_model(moved, "x")


def test_models_stored_before_regions_keep_loading():
    loaded = load_model("model_store", "lwr4-grasp", 1)
    assert "robot_files" not in loaded.manifest and "goal_region" not in loaded.manifest
    planner = Planner(loaded)
    assert planner.region.points_m is None and np.allclose(planner.region.box_m, legacy_region().box_m)
    out = planner.plan_batch([PlanRequest(goal=(0.0, -0.7, 0.2), c=0), PlanRequest(goal=(0.0, -0.7, 3.0), c=0)])
    assert out[0].goal_error_m < 1e-4
    assert isinstance(out[1], UnreachableGoalError) and "workspace box" in out[1].message


def test_atp_train_names_a_bad_robot(tmp_path):
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot name='x'>\n<link name='a'>\n</robot>\n")
    out = subprocess.run([sys.executable, "-m", "atp.cli.train", PAPER_DEMOS, "--robot", str(bad), "--store",
                          str(tmp_path / "s"), "--name", "t", *QUICK], capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and "bad.urdf: not well-formed XML: mismatched tag: line 3" in out.stderr
    spec = EXAMPLE_ARMS["panda"]
    out = subprocess.run([sys.executable, "-m", "atp.cli.train", PAPER_DEMOS, "--robot", str(spec.urdf_path()),
                          "--store", str(tmp_path / "s"), "--name", "t", *QUICK], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 2 and "no single obvious tip" in out.stderr and "panda_leftfinger" in out.stderr
    out = subprocess.run([sys.executable, "-m", "atp.cli.train", PAPER_DEMOS, "--robot", str(spec.urdf_path()),
                          "--ee-link", "panda_hand", "--store", str(tmp_path / "s"), "--name", "t", *QUICK],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and "recorded on robot 'lwr4', not 'panda'" in out.stderr
    assert not (tmp_path / "s").exists() or not any((tmp_path / "s").rglob("manifest.json"))

"""The generalization benchmark's ground truth and goals (bench/ground_truth.py, bench/generalization.py)."""

import json
from pathlib import Path

import numpy as np

from atp.learn.demos import load_demonstrations
from atp_sim.teach import KeyPose, teach_by_key_poses
from bench.generalization import HELDOUT_MIN_DISTANCE_M, goal_region, heldout_goals
from bench.ground_truth import STATUS_OK, STATUS_UNREACHABLE, load_teacher, teach_many

from conftest import PAPER_DEMOS

SHORT_S = 0.2        # key poses this far apart in time: 40 dense IK solves, a test of seconds


def test_teach_many_is_the_teachers_procedure(lwr4):
    home = lwr4.fk_pose(lwr4.home)
    rot = home[:3, :3]
    keys = [[KeyPose(home[:3, 3] + np.array(d), rot, SHORT_S), KeyPose(home[:3, 3] + 2 * np.array(d), rot, SHORT_S)]
            for d in ([0.02, -0.03, -0.04], [-0.03, 0.01, -0.05])]
    out = teach_many(lwr4, keys, 20)
    for k, (traj, status) in zip(keys, out):
        expected, _ = teach_by_key_poses(lwr4, k, 20)
        assert status == STATUS_OK
        np.testing.assert_allclose(traj, expected, atol=1e-12)
    far = [KeyPose(home[:3, 3] + np.array([0.0, 0.0, 2.0]), rot, SHORT_S)]      # out of reach
    assert teach_many(lwr4, [far], 20) == [(None, STATUS_UNREACHABLE)]


def test_teachers_style_keys_at_the_paper_goal_are_the_stored_demos(lwr4):
    teacher = load_teacher()
    demos = load_demonstrations(PAPER_DEMOS, lwr4)
    styles = teacher.style_keys(lwr4, lwr4.fk(demos.positions[0, -1]))
    assert [label for label, _ in styles] == list(demos.labels)
    # the stored demonstrations end on their last key pose (the goal) with its orientation
    for (label, keys), demo in zip(styles, demos.positions):
        pose = lwr4.fk_pose(demo[-1])
        np.testing.assert_allclose(pose[:3, 3], keys[-1].position, atol=1e-6)
        np.testing.assert_allclose(pose[:3, :3], keys[-1].rotation, atol=1e-5)


def test_heldout_goals_cover_the_region_and_avoid_the_demo_goal(lwr4):
    demos = load_demonstrations(PAPER_DEMOS, lwr4).positions
    manifest = json.loads(Path("model_store/lwr4-grasp/v1/manifest.json").read_text())
    region, source = goal_region(lwr4, demos, manifest)
    assert "recomputed" in source          # v1 predates goal regions
    box = np.asarray(region.box_m)
    demo_goals = lwr4.fk(demos[:, -1])
    goals = heldout_goals(region, 5, demo_goals)
    assert len(goals) >= 60
    assert np.all((goals >= box[:, 0]) & (goals <= box[:, 1])) and np.all(region.contains(goals))
    assert np.linalg.norm(goals[:, None] - demo_goals[None], axis=-1).min() > HELDOUT_MIN_DISTANCE_M
    # a model that carries a region is measured over it
    manifest_with = dict(manifest, goal_region=region.to_dict())
    assert "manifest" in goal_region(lwr4, demos, manifest_with)[1]

"""The family benchmark's teacher (bench/family.py) and its pairing and scoring (bench/bench_family.py),
without training: the teacher is deterministic and is teach_by_key_poses' procedure; the kinds, the
demonstrated and held-out goals are as the benchmark needs them; every trajectory is a clean one; the
detour depends on the goal so that warping the nearest demonstration misses the teacher."""

import numpy as np
import pytest

from atp.constants import PAPER_GOAL_M
from atp.learn.demos import load_demonstrations
from atp_sim.teach import teach_by_key_poses
from bench import bench_family, family
from bench.generalization import ProjectedDemoMethod

MIN_KINDS, MIN_DEMO_GOALS = 3, 5
HELDOUT_COUNT_RANGE = (20, 40)
# Warping the kind's nearest demonstration onto a held-out goal (the projection) misses the teacher's
# trajectory there by at least this much (median joint RMS over the pairs, and per kind): measured
# 0.045 rad (side 0.038, top 0.045, sweep 0.064); the projection's own goal error is ~1e-13 m.
WARP_MISS_MEDIAN_RAD = 0.03
WARP_MISS_PER_KIND_RAD = 0.025
# The detours' non-linearity itself: at the middle of the box the lift, descent and offset are this
# much above the mean of their values at the two ends of their axis (linear would be 0).
DETOUR_BOW_M = 0.1


@pytest.fixture(scope="module")
def demos(lwr4):
    return family.demonstrations(lwr4)


@pytest.fixture(scope="module")
def truth(lwr4):
    return family.ground_truth(lwr4)


def kind_of(demos):
    return np.array([family.kinds().index(label.rsplit("_", 1)[0]) for label in demos.labels])


def test_kinds_and_their_demonstrated_goals():
    kinds = family.kinds()
    assert len(kinds) >= MIN_KINDS and len(set(kinds)) == len(kinds)
    box = family.box_m()
    np.testing.assert_allclose(box.mean(axis=1), PAPER_GOAL_M)
    for kind in kinds:
        goals = family.demo_goals(kind)
        assert goals.shape[0] >= MIN_DEMO_GOALS and goals.shape[1] == 3
        assert np.all((goals >= box[:, 0] - 1e-12) & (goals <= box[:, 1] + 1e-12))
        assert np.linalg.norm(goals[:, None] - goals[None], axis=-1)[np.triu_indices(len(goals), 1)].min() > 0.05
    with pytest.raises(KeyError):
        family.demo_goals("no_such_kind")


def test_heldout_goals_are_inside_the_demonstrated_ones_and_away_from_them():
    goals = family.heldout_goals()
    assert HELDOUT_COUNT_RANGE[0] <= len(goals) <= HELDOUT_COUNT_RANGE[1]
    box = family.box_m()
    assert np.all((goals > box[:, 0]) & (goals < box[:, 1]))
    for kind in family.kinds():
        demo = family.demo_goals(kind)
        assert np.all(family.inside_hull(goals, demo, family.HULL_MARGIN_M))
        assert np.linalg.norm(goals[:, None] - demo[None], axis=-1).min() >= family.HELDOUT_MIN_DISTANCE_M
    # the hull test itself: a demonstrated goal is on the hull, not inside it; the centroid is inside
    demo = family.demo_goals(family.kinds()[0])
    assert not family.inside_hull(demo[:1], demo, 1e-9)[0]
    assert family.inside_hull(demo.mean(axis=0)[None], demo, family.HULL_MARGIN_M)[0]


def test_the_teacher_is_deterministic_and_batches_goal_by_goal(lwr4, truth):
    kind, goal = "top", truth["goals"][0]
    once, again = family.teach(lwr4, kind, goal), family.teach(lwr4, kind, goal)
    assert np.array_equal(once, again)
    np.testing.assert_allclose(once, truth["positions"][family.kinds().index(kind), 0], atol=1e-12, rtol=0)


def test_the_teacher_is_teach_by_key_poses_with_the_last_waypoint_polished(lwr4):
    goal = np.array(PAPER_GOAL_M)
    expected, _ = teach_by_key_poses(lwr4, family.side_keys(lwr4, goal), family.NUM_WAYPOINTS,
                                     family.DENSE_IK_ITERATIONS)
    taught = family.teach(lwr4, "side", goal)
    np.testing.assert_allclose(taught[:-1], expected[:-1], atol=1e-12, rtol=0)
    np.testing.assert_allclose(taught[-1], expected[-1], atol=1e-4, rtol=0)
    pose = lwr4.fk_pose(taught[-1])
    keys = family.side_keys(lwr4, goal)
    assert np.linalg.norm(pose[:3, 3] - goal) < 1e-9
    np.testing.assert_allclose(pose[:3, :3], keys[-1].rotation, atol=1e-6)


def _assert_clean(robot, positions, goals):
    assert not np.isnan(positions).any()
    assert np.all(np.linalg.norm(robot.fk(positions[..., -1, :]) - goals, axis=-1) < family.GOAL_TOL_M)
    assert np.all(robot.within_limits(positions))
    assert np.abs(np.diff(positions, axis=-2)).max() < family.MAX_STEP_RAD
    np.testing.assert_array_equal(positions[..., 0, :], np.broadcast_to(robot.home, positions[..., 0, :].shape))


def test_every_demonstration_and_heldout_truth_is_clean(lwr4, demos, truth):
    kinds = family.kinds()
    assert demos.positions.shape == (sum(len(family.demo_goals(k)) for k in kinds), family.NUM_WAYPOINTS, lwr4.dof)
    assert demos.labels[:2] == (f"{kinds[0]}_0", f"{kinds[0]}_1")
    goals = np.concatenate([family.demo_goals(k) for k in kinds])
    _assert_clean(lwr4, demos.positions, goals)
    assert np.all(truth["status"] == family.STATUS_OK), "the teacher teaches every kind at every held-out goal"
    _assert_clean(lwr4, truth["positions"], truth["goals"][None])


def test_the_teacher_refuses_what_it_cannot_teach(lwr4):
    far = np.array([[0.0, -1.5, 0.2], list(PAPER_GOAL_M)])          # out of the arm's reach; the paper's goal
    taught, status = family.teach_batch(lwr4, "top", far)
    assert status == [family.STATUS_UNREACHABLE, family.STATUS_OK]
    assert np.isnan(taught[0]).all() and not np.isnan(taught[1]).any()
    assert family.teach(lwr4, "top", far[0]) is None


def test_the_kinds_differ_clearly_in_shape(demos):
    p = demos.positions
    rms = np.sqrt(((p[:, None] - p[None]) ** 2).mean(axis=(2, 3)))
    np.fill_diagonal(rms, np.inf)
    kind = kind_of(demos)
    assert np.array_equal(kind[rms.argmin(axis=1)], kind), "every demonstration's nearest is of its own kind"


def test_the_demonstrations_file_is_atp_trains_input(lwr4, demos, tmp_path):
    path = tmp_path / "family.npz"
    family.make_demos(path, lwr4)
    loaded = load_demonstrations(path, lwr4)
    assert loaded.labels == demos.labels
    np.testing.assert_array_equal(loaded.positions, demos.positions)


def test_the_detours_are_non_linear_in_the_goal():
    box, centre = family.box_m(), family.BOX_CENTRE_M
    for fn, axis in ((family.side_lift_m, 0), (family.top_descent_m, 1), (family.sweep_offset_m, 1)):
        ends = [fn(np.where(np.arange(3) == axis, box[axis, side], centre)) for side in (0, 1)]
        assert fn(centre) - np.mean(ends) > DETOUR_BOW_M, fn.__name__
    # the yaws follow atan2: their slope across the box is not constant
    for fn in (family.side_yaw_rad, family.top_yaw_rad):
        xs = np.linspace(box[0, 0], box[0, 1], 5)
        yaw = np.array([fn(np.array([x, box[1, 1], centre[2]])) for x in xs])
        slopes = np.diff(yaw)
        assert slopes.max() > 1.05 * slopes.min() > 0, fn.__name__


def test_warping_the_nearest_demonstration_misses_the_teacher(lwr4, demos, truth):
    kinds, kind = family.kinds(), kind_of(demos)
    todo = bench_family.pairs(truth, lwr4.fk(demos.positions[:, -1]), kind)
    assert len(todo) == len(kinds) * len(truth["goals"])
    for p in todo:                      # the pair's demonstration: its kind, the nearest demo goal
        members = np.flatnonzero(kind == p["kind_index"])
        dist = np.linalg.norm(lwr4.fk(demos.positions[members, -1]) - truth["goals"][p["goal_index"]], axis=1)
        assert p["demo"] == members[dist.argmin()]
    rows = bench_family.run_baseline(ProjectedDemoMethod(lwr4, demos.positions), lwr4, truth, todo)
    summary = bench_family.summarize(rows, kinds)
    assert summary["failed"] == 0 and summary["goal_error_m"]["max"] < family.GOAL_TOL_M
    assert summary["joint_rms_rad"]["median"] > WARP_MISS_MEDIAN_RAD
    assert min(summary["joint_rms_rad_median_per_kind"].values()) > WARP_MISS_PER_KIND_RAD

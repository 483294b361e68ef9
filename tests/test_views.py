"""Views of a motion for any arm (atp.robot.views, atp_ui.camera): the plane in which the hand moves
most, equal aspect, limits from the motion and the arm's reach; the executed-motion picture of a Panda
motion (it reaches along x) is drawn in x-z at the arm's scale, not as a sliver in lwr4's y-z axes."""

from __future__ import annotations

import numpy as np
import pytest
import yourdfpy

from atp.robot.kinematics import resolve_robot
from atp.robot.views import MARGIN_PER_REACH, MIN_SPAN_PER_REACH, choose_view, reach_m, view_limits
from atp_sim.render import clip_polyline, motion_figure
from atp_sim.tasks import EXAMPLE_ARMS
from atp_ui.camera import DISTANCE_PER_REACH, chain_reach_m, default_camera
from atp_ui.kinematics import ChainFK

T = np.linspace(0.0, 1.0, 40)[:, None]


def _spans(limits: np.ndarray) -> np.ndarray:
    return limits[:, 1] - limits[:, 0]


def _contains(limits: np.ndarray, pts: np.ndarray, margin: float = 0.0) -> bool:
    return bool(np.all(pts >= limits[:, 0] + margin - 1e-12) and np.all(pts <= limits[:, 1] - margin + 1e-12))


@pytest.fixture(scope="module")
def panda():
    spec = EXAMPLE_ARMS["panda"]
    return resolve_robot(str(spec.urdf_path()), ee_link=spec.ee_link, home=spec.home)


# --- atp.robot.views ---------------------------------------------------------------------------------
def test_a_motion_along_x_picks_a_plane_containing_x():
    reach_along_x = np.array([0.3, 0.0, 0.6]) + T * np.array([0.25, 0.0, -0.2])      # the Panda's grasp
    assert choose_view(reach_along_x, 1.0).plane == (0, 2)
    reach_along_y = np.array([0.0, -0.3, 0.6]) + T * np.array([0.0, -0.4, -0.3])     # the lwr4's
    assert choose_view(reach_along_y, 1.0).plane == (1, 2)
    sweep = np.stack([0.5 * np.cos(T[:, 0]), 0.5 * np.sin(T[:, 0]), np.full(len(T), 0.4)], axis=1)
    view = choose_view(sweep, 1.0)
    assert view.plane == (0, 1) and view.title == "top view (x-y)"
    assert view.other_plane == (1, 2)          # the sweep goes farther along y (0.42 m) than along x (0.23 m)
    # all three alike (a point, a cube's corners): a side view, z up
    assert choose_view(np.zeros((1, 3)), 1.0).plane[1] == 2


def test_limits_are_equal_aspect_and_contain_the_points_with_a_margin():
    rng = np.random.default_rng(0)
    for reach in (0.4, 1.2):
        pts = rng.uniform(-0.5, 0.5, (50, 3)) * reach * np.array([1.0, 0.3, 0.6]) + [0.2 * reach, 0, 0.3 * reach]
        lim = view_limits(pts, reach)
        assert lim.shape == (3, 2)
        np.testing.assert_allclose(_spans(lim), _spans(lim)[0])
        assert _contains(lim, pts, MARGIN_PER_REACH * reach)


def test_a_small_arm_gets_smaller_limits_than_a_big_one():
    motion = np.array([0.3, 0.0, 0.6]) + T * np.array([0.25, 0.0, -0.2])
    small, big = view_limits(0.5 * motion, 0.5), view_limits(motion, 1.0)      # the same task at each arm's scale
    np.testing.assert_allclose(_spans(small), 0.5 * _spans(big))
    np.testing.assert_allclose(small, 0.5 * big)
    assert np.all(_spans(view_limits(motion, 0.8)) < _spans(view_limits(motion, 1.6)))   # the same motion
    # A tiny motion is not blown up to the panel: the view spans a share of the arm's reach.
    tiny = np.array([0.5, 0.0, 0.4]) + T * np.array([0.01, 0.0, 0.005])
    assert _spans(view_limits(tiny, 1.0))[0] == pytest.approx(MIN_SPAN_PER_REACH)


def test_limits_stay_within_the_reach_and_still_show_the_points():
    near_the_edge = np.array([0.95, 0.0, 0.1]) + T * np.array([0.02, 0.0, 0.0])
    lim = view_limits(near_the_edge, 1.0)
    bound = 1.0 + MARGIN_PER_REACH
    assert np.all(lim[:, 0] >= -bound - 1e-12) and np.all(lim[:, 1] <= bound + 1e-12)
    assert _contains(lim, near_the_edge, MARGIN_PER_REACH)
    whole_sphere = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
    np.testing.assert_allclose(view_limits(whole_sphere, 1.0), [[-bound, bound]] * 3)
    # a reach given too small does not cut the motion off
    assert _contains(view_limits(near_the_edge, 0.3), near_the_edge)


def test_show_points_widen_the_limits_but_do_not_choose_the_plane():
    hand = np.array([0.3, 0.0, 0.6]) + T * np.array([0.25, 0.0, -0.2])
    arm = np.array([[0.0, 0.0, 0.0], [0.0, 0.6, 0.3]])           # far along y: drawn, not chosen by
    view = choose_view(hand, 1.0, show=arm)
    assert view.plane == (0, 2) and _contains(view.limits, np.concatenate([hand, arm]))


def test_reach_is_an_upper_bound_close_to_the_sampled_reach(lwr4, panda):
    rng = np.random.default_rng(1)
    for robot, within in ((lwr4, 1.01), (panda, 1.15)):
        q = rng.uniform(robot.lower, robot.upper, (5000, robot.dof))
        sampled = np.linalg.norm(robot.fk(q), axis=1).max()
        assert sampled <= reach_m(robot) + 1e-9 and reach_m(robot) < within * sampled


# --- atp_sim.render -----------------------------------------------------------------------------------
def test_the_pandas_picture_is_drawn_in_its_own_plane_at_its_scale(panda):
    """A Panda motion from home (shoulder and elbow: the hand goes forward along x and up): the 2-D panel
    is x-z, equal aspect, and the motion and the arm fill it (before: lwr4's fixed y-z axes, the Panda
    5 cm wide in a panel 1.6 m wide)."""
    q = panda.home + T * np.array([0.0, 0.6, 0.0, 0.8, 0.0, -0.3, 0.0])
    fig = motion_figure(panda, q, executed=q[::4])
    ax3, side, top = fig.axes[:3]
    assert side.get_xlabel() == "x (m)" and side.get_ylabel() == "z (m)" and "x-z" in side.get_title()
    assert top.get_xlabel() == "x (m)" and top.get_ylabel() == "y (m)"
    hand = panda.fk(q)
    arm_x = np.array([0.0, hand[:, 0].max()])
    for ax in (side, top):
        (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
        assert ax.get_aspect() == 1.0 and x1 - x0 == pytest.approx(y1 - y0)
        assert x0 < arm_x.min() and arm_x.max() < x1
        # the arm (base to hand, ~0.5 m along x) spans much of the panel: not a sliver
        assert (arm_x.max() - arm_x.min()) / (x1 - x0) > 0.4
        assert x1 - x0 < 1.5 * reach_m(panda)
    lims3 = np.array([ax3.get_xlim(), ax3.get_ylim(), ax3.get_zlim()])
    np.testing.assert_allclose(lims3[:, 1] - lims3[:, 0], lims3[0, 1] - lims3[0, 0])
    np.testing.assert_allclose(lims3, [side.get_xlim(), top.get_ylim(), side.get_ylim()])     # one view, every panel


def test_obstacle_lines_are_cut_to_the_3d_box():
    box = np.array([[-1.0, 1.0], [-1.0, 1.0], [0.0, 1.0]])
    line = np.array([[-2.0, 0.0, 0.5], [2.0, 0.0, 0.5], [2.0, 3.0, 0.5]])     # through the box, then outside
    cut = clip_polyline(line, box)
    np.testing.assert_allclose(cut[:2], [[-1.0, 0.0, 0.5], [1.0, 0.0, 0.5]])
    assert len(cut) == 3 and np.isnan(cut[2]).all()
    assert clip_polyline(np.array([[2.0, 2.0, 2.0], [3.0, 2.0, 2.0]]), box).shape == (0, 3)


# --- atp_ui.camera --------------------------------------------------------------------------------------
def test_the_pages_camera_looks_across_the_plane_the_hand_moves_in():
    lwr4_like = np.array([0.0, -0.4, 0.6]) + T * np.array([0.0, -0.3, -0.4])
    panda_like = np.array([0.3, 0.0, 0.6]) + T * np.array([0.25, 0.0, -0.2])
    for pts, normal in ((lwr4_like, np.array([1.0, 0.0, 0.0])), (panda_like, np.array([0.0, -1.0, 0.0]))):
        position, look_at = default_camera(pts, 1.2)
        box = np.concatenate([pts, np.zeros((1, 3))])
        np.testing.assert_allclose(look_at, (box.min(axis=0) + box.max(axis=0)) / 2)   # the arm and its motion
        seen_from = (position - look_at) / np.linalg.norm(position - look_at)
        assert seen_from @ normal > np.cos(np.radians(45.0))          # across the plane, not along it
        assert position[2] > look_at[2]                               # from a little above
        assert np.linalg.norm(position - look_at) == pytest.approx(DISTANCE_PER_REACH * 1.2)
    # the same task on an arm half the size: the camera half as far
    small = default_camera(0.5 * panda_like, 0.6)
    big = default_camera(panda_like, 1.2)
    np.testing.assert_allclose(small[0], 0.5 * big[0])
    np.testing.assert_allclose(small[1], 0.5 * big[1])


def test_the_pages_reach_is_atps(lwr4):
    urdf = yourdfpy.URDF.load(str(lwr4.urdf_path), build_scene_graph=False, load_meshes=False)
    fk = ChainFK.from_urdf(urdf, lwr4.ee_link, lwr4.joint_names)
    assert chain_reach_m(fk) == pytest.approx(reach_m(lwr4), rel=1e-6)

"""The page's pure parts: latest-wins ordering, the hand-path kinematics against atp's, the obstacle
hook, and the constants the page repeats because it cannot import atp."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
import yourdfpy

from atp_ui import config as C
from atp_ui.kinematics import ChainFK, segments
from atp_ui.latest import LatestWins
from atp_ui.obstacles import draw_obstacles, rpy_to_wxyz
from atp_ui.page import code_labels, region_box

# atp compiles its chain from pytorch-kinematics' float32 parse of the URDF (~1e-7 m rounding); 1 um is far
# below what a drawing shows.
FK_TOLERANCE_M = 1e-6


def test_latest_wins_runs_the_newest_and_never_delivers_an_older_result():
    gate = threading.Event()
    ran, delivered = [], []

    def run(x):
        ran.append(x)
        if x == 0:
            gate.wait(5)          # the first request is slow: 1..9 arrive while it runs
        return x * 10

    done = threading.Event()

    def deliver(seq, req, res):
        delivered.append((seq, req, res))
        if req == 9:
            done.set()

    lw = LatestWins(run, deliver)
    try:
        lw.submit(0)
        time.sleep(0.05)
        for i in range(1, 10):
            lw.submit(i)
        gate.set()
        assert done.wait(5)
        assert ran == [0, 9]                       # 1..8 were overtaken while 0 ran
        assert delivered == [(1, 0, 0), (10, 9, 90)]
        assert lw.dropped == 8
        assert [s for s, _, _ in delivered] == sorted(s for s, _, _ in delivered)
    finally:
        lw.close()


def test_latest_wins_delivers_exceptions_as_results():
    got = []
    done = threading.Event()
    lw = LatestWins(lambda x: 1 / x, lambda s, r, res: (got.append(res), done.set()))
    try:
        lw.submit(0)
        assert done.wait(5)
        assert isinstance(got[0], ZeroDivisionError)
    finally:
        lw.close()


@pytest.mark.parametrize("robot_name", ["lwr4", "iiwa"])
def test_hand_paths_match_atp_kinematics(robot_name, rng):
    from atp.robot.kinematics import get_robot

    robot = get_robot(robot_name)
    urdf = yourdfpy.URDF.load(str(robot.urdf_path), build_scene_graph=False, load_meshes=False)
    fk = ChainFK.from_urdf(urdf, robot.ee_link, robot.joint_names)
    q = rng.uniform(robot.lower, robot.upper, size=(64, robot.dof))
    np.testing.assert_allclose(fk.positions(q), robot.fk(q), atol=FK_TOLERANCE_M, rtol=0)
    np.testing.assert_allclose(fk.positions(q[3]), robot.fk(q[3]), atol=FK_TOLERANCE_M, rtol=0)
    with pytest.raises(ValueError, match=r"q: expected shape \(B, 7\)"):
        fk.positions(np.zeros((2, 6)))


def test_unknown_tip_link_is_refused(lwr4):
    urdf = yourdfpy.URDF.load(str(lwr4.urdf_path), build_scene_graph=False, load_meshes=False)
    with pytest.raises(ValueError, match="tip link 'nope'"):
        ChainFK.from_urdf(urdf, "nope", lwr4.joint_names)


def test_segments_of_a_polyline():
    p = np.arange(12.0).reshape(4, 3)
    s = segments(p)
    assert s.shape == (3, 2, 3)
    np.testing.assert_array_equal(s[1], p[1:3])


def test_constants_repeated_from_atp_agree():
    from atp import constants
    from atp.learn.evaluation import INFORMATIVE_KL_NATS

    box = getattr(constants, "PAPER_WORKSPACE_BOX_M", None) or constants.WORKSPACE_BOX_M
    assert np.allclose(C.PAPER_WORKSPACE_BOX_M, box)
    assert C.INFORMATIVE_KL_NATS == INFORMATIVE_KL_NATS


def test_goal_region_from_the_manifest_or_the_paper_box():
    assert np.allclose(region_box({}), C.PAPER_WORKSPACE_BOX_M)
    box = [[0, 0.1], [-0.5, -0.4], [0.2, 0.3]]
    assert np.allclose(region_box({"goal_region": {"box_m": box, "margin_m": 0.05, "points_m": []}}), box)


def test_code_labels_name_the_demonstrations_of_each_code():
    manifest = {"demonstrations": {"labels": ["a", "b", "c"]}, "demo_codes": [1, 1, 0]}
    assert code_labels(manifest, 3) == ["0: c", "1: a, b", "2: (no demonstration)"]


def test_rpy_to_quaternion():
    assert np.allclose(rpy_to_wxyz((0, 0, 0)), (1, 0, 0, 0))
    w, x, y, z = rpy_to_wxyz((0, 0, np.pi / 2))          # yaw 90 degrees about z
    assert np.allclose((w, x, y, z), (np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)))


def test_obstacles_are_drawn_and_bad_ones_refused():
    import viser
    from atp_client.zconfig import free_loopback_port

    server = viser.ViserServer(host="127.0.0.1", port=free_loopback_port(), verbose=False)
    try:
        obs = [{"shape": "sphere", "center": [0, -0.6, 0.3], "radius": 0.05},
               {"shape": "box", "center": [0.1, -0.6, 0.1], "half_extents": [0.05, 0.05, 0.1], "rpy": [0, 0, 0.3]},
               {"shape": "cylinder", "center": [-0.1, -0.6, 0.1], "radius": 0.03, "height": 0.2}]
        handles = draw_obstacles(server.scene, obs)
        assert len(handles) == 3
        assert np.allclose(handles[1].position, (0.1, -0.6, 0.1))
        with pytest.raises(ValueError, match=r"obstacles\.0\.shape"):
            draw_obstacles(server.scene, [{"shape": "cone", "center": [0, 0, 0]}], root="/bad")
        with pytest.raises(ValueError, match=r"obstacles\.0\.center"):
            draw_obstacles(server.scene, [{"shape": "sphere", "center": [0, 0], "radius": 1}], root="/bad")
    finally:
        server.stop()

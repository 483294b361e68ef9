"""Demonstration files: the paper's demos, round trips through every format, and refusals that name
the file, the demonstration and the field."""

import json

import numpy as np
import pytest

from atp.constants import NUM_WAYPOINTS, PAPER_GOAL_M
from atp.learn.demos import Demonstrations, load_demonstrations, save_demonstrations
from atp.errors import DemonstrationFileError
from atp.metric import smoothness_cost

from conftest import PAPER_DEMOS

DEMO_GOAL_TOL_M = 1e-6


def test_paper_demos_start_home_and_end_at_goal(lwr4):
    demos = load_demonstrations(PAPER_DEMOS, lwr4, num_waypoints=NUM_WAYPOINTS)
    assert demos.positions.shape == (4, NUM_WAYPOINTS, 7)
    assert [l.split("_")[0] for l in demos.labels] == ["bottle", "bottle", "bag", "bag"]
    np.testing.assert_allclose(demos.positions[:, 0], np.repeat(lwr4.home[None], 4, 0), atol=1e-12)
    ends = lwr4.fk(demos.positions[:, -1])
    assert np.linalg.norm(ends - np.array(PAPER_GOAL_M), axis=1).max() < DEMO_GOAL_TOL_M
    # Taught motions are smooth: no waypoint-to-waypoint jerks (second differences well below 0.05 rad).
    acc = np.diff(demos.positions, 2, axis=1)
    assert np.abs(acc).max() < 0.05
    # Pairs differ from each other: bottles approach at different angles, bags have different hand yaw.
    p = demos.positions
    assert np.abs(p[0] - p[1]).max() > 0.2 and np.abs(p[2] - p[3]).max() > 0.2
    assert np.all(smoothness_cost(p) > 0)


def test_paper_demos_bottle_and_bag_hand_orientation(lwr4):
    demos = load_demonstrations(PAPER_DEMOS, lwr4)
    tool_z = lwr4.fk_pose(demos.positions[:, -1])[:, :3, 2]
    # Bottles from the side (hand not pointing down), bags from above (hand pointing straight down).
    assert np.all(tool_z[:2, 2] > -0.6)
    np.testing.assert_allclose(tool_z[2:], [[0, 0, -1], [0, 0, -1]], atol=1e-5)


@pytest.mark.parametrize("suffix", [".npz", ".csv", ".json"])
def test_round_trip(tmp_path, lwr4, suffix):
    demos = load_demonstrations(PAPER_DEMOS, lwr4)
    path = tmp_path / f"d{suffix}"
    save_demonstrations(path, demos)
    back = load_demonstrations(path, lwr4)
    np.testing.assert_array_equal(back.positions, demos.positions)
    assert back.joint_names == demos.joint_names


def _json_file(tmp_path, demos_list, **extra):
    doc = {"robot": "lwr4", "demonstrations": [{"label": f"d{i}", "positions": d} for i, d in enumerate(demos_list)]}
    doc.update(extra)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(doc))
    return path


def _good(lwr4, t=5):
    return np.repeat(lwr4.home[None], t, 0).tolist()


def test_nan_is_refused_naming_file_demo_field(tmp_path, lwr4):
    bad = _good(lwr4)
    bad[3][2] = float("nan")
    path = tmp_path / "bad.npz"
    np.savez(path, positions=np.array([_good(lwr4), bad]))
    with pytest.raises(DemonstrationFileError, match=r"bad\.npz, demonstration 1, field 'positions': non-finite"):
        load_demonstrations(path, lwr4)


def test_inf_in_csv_is_refused(tmp_path, lwr4):
    path = tmp_path / "bad.csv"
    names = ",".join(lwr4.joint_names)
    path.write_text(f"demo,waypoint,{names}\n0,0,{','.join(['0'] * 7)}\n0,1,inf,{','.join(['0'] * 6)}\n")
    with pytest.raises(DemonstrationFileError, match=r"bad\.csv, demonstration 0, field 'positions': non-finite"):
        load_demonstrations(path, lwr4)


def test_wrong_joint_count_is_refused(tmp_path, lwr4):
    path = _json_file(tmp_path, [_good(lwr4), [r[:6] for r in _good(lwr4)]])
    with pytest.raises(DemonstrationFileError, match=r"demonstration 1, field 'positions': expected 7 joints"):
        load_demonstrations(path, lwr4)


def test_ragged_waypoints_are_refused(tmp_path, lwr4):
    rows = _good(lwr4)
    rows[2] = rows[2] + [0.0]
    path = _json_file(tmp_path, [rows])
    with pytest.raises(DemonstrationFileError, match=r"demonstration 0, field 'positions': waypoints of different"):
        load_demonstrations(path, lwr4)


def test_ragged_demonstrations_are_refused(tmp_path, lwr4):
    path = _json_file(tmp_path, [_good(lwr4, 5), _good(lwr4, 6)])
    with pytest.raises(DemonstrationFileError, match=r"bad\.json, field 'positions': demonstrations have different"):
        load_demonstrations(path, lwr4)


def test_outside_limits_is_refused(tmp_path, lwr4):
    rows = _good(lwr4)
    rows[4][1] = 2.5  # joint 2 limit is 120 deg = 2.094 rad
    path = _json_file(tmp_path, [_good(lwr4), _good(lwr4), rows])
    with pytest.raises(DemonstrationFileError, match=r"demonstration 2, field 'positions': waypoint 4, joint lwr4_joint_2"):
        load_demonstrations(path, lwr4)


def test_wrong_robot_and_joint_names_are_refused(tmp_path, lwr4):
    path = _json_file(tmp_path, [_good(lwr4)], robot="iiwa")
    with pytest.raises(DemonstrationFileError, match="field 'robot'"):
        load_demonstrations(path, lwr4)
    path = _json_file(tmp_path, [_good(lwr4)], joint_names=[f"j{i}" for i in range(7)])
    with pytest.raises(DemonstrationFileError, match="field 'joint_names'"):
        load_demonstrations(path, lwr4)


def test_malformed_json_and_unknown_format(tmp_path, lwr4):
    path = tmp_path / "x.json"
    path.write_text("{not json")
    with pytest.raises(DemonstrationFileError, match=r"x\.json: not valid JSON"):
        load_demonstrations(path, lwr4)
    other = tmp_path / "x.txt"
    other.write_text("1")
    with pytest.raises(DemonstrationFileError, match="unknown format"):
        load_demonstrations(other, lwr4)


def test_save_is_atomic(tmp_path, lwr4, monkeypatch):
    demos = load_demonstrations(PAPER_DEMOS, lwr4)
    path = tmp_path / "d.npz"
    save_demonstrations(path, demos)
    before = path.read_bytes()

    def boom(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez", boom)
    with pytest.raises(OSError):
        save_demonstrations(path, Demonstrations("lwr4", demos.joint_names, demos.positions[:1], demos.labels[:1]))
    assert path.read_bytes() == before

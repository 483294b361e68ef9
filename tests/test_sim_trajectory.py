"""The simulator's pure parts (trajectory parsing, safety checks, the reference it follows, pictures)
and teaching by recording on the simulated arm (the `atp-sim teach` CLI as a subprocess)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from atp.constants import NUM_WAYPOINTS, PAPER_GOAL_M
from atp.learn.demos import load_demonstrations
from atp.errors import InvalidArgumentError
from atp_sim.config import START_TOLERANCE_RAD
from atp_sim.render import render_motion
from atp_sim.trajectory import Reference, check_limits, check_start, decode_payload, parse_trajectory

PAPER_DEMOS = "model_store/demos/paper_grasps_lwr4.npz"
REFERENCE_TOL_RAD = 1e-12
FD_STEP_S = 1e-6
FD_TOL_RAD_S = 1e-5


@pytest.fixture(scope="module")
def demo_doc(lwr4):
    demos = load_demonstrations(PAPER_DEMOS, lwr4)
    times = np.linspace(0.0, 4.0, demos.positions.shape[1])
    return {"joint_names": list(lwr4.joint_names), "positions": demos.positions[0].tolist(),
            "time_from_start": times.tolist()}


def test_reference_starts_at_the_arm_and_ends_on_the_last_waypoint(lwr4, demo_doc):
    traj = parse_trajectory(demo_doc, lwr4)
    offset = np.full(lwr4.dof, 0.01)
    ref = Reference(traj, offset)
    q0, qd0 = ref(0.0)
    np.testing.assert_allclose(q0, traj.positions[0] + offset, atol=REFERENCE_TOL_RAD)
    np.testing.assert_allclose(qd0, 0.0, atol=1e-9)
    q1, qd1 = ref(traj.duration_s)
    np.testing.assert_allclose(q1, traj.positions[-1], atol=REFERENCE_TOL_RAD)
    np.testing.assert_allclose(ref(traj.duration_s + 1.0)[0], traj.positions[-1], atol=REFERENCE_TOL_RAD)
    t = np.linspace(0.1, traj.duration_s - 0.1, 7)
    fd = (ref(t + FD_STEP_S)[0] - ref(t - FD_STEP_S)[0]) / (2 * FD_STEP_S)
    np.testing.assert_allclose(ref(t)[1], fd, atol=FD_TOL_RAD_S)


def test_joint_names_are_reordered_and_bare_trajectories_accepted(lwr4, demo_doc):
    perm = [6, 5, 4, 3, 2, 1, 0]
    shuffled = {"joint_names": [demo_doc["joint_names"][i] for i in perm],
                "positions": np.asarray(demo_doc["positions"])[:, perm].tolist(),
                "time_from_start": demo_doc["time_from_start"]}
    np.testing.assert_array_equal(parse_trajectory(shuffled, lwr4).positions, np.asarray(demo_doc["positions"]))
    bare = parse_trajectory({k: demo_doc[k] for k in ("positions", "time_from_start")}, lwr4)
    assert bare.velocities is None and bare.goal is None


@pytest.mark.parametrize("change, field, match", [
    ({"positions": [[0.0] * 7]}, "positions", "2..100000 waypoints"),
    ({"time_from_start": [0.0] * NUM_WAYPOINTS}, "time_from_start", "strictly increasing"),
    ({"joint_names": ["x"] * 7}, "joint_names", "do not match"),
    ({"goal": [0.0, 1.0]}, "goal", "3 numbers"),
    ({"velocities": [[0.0] * 7] * 3}, "velocities", "expected shape"),
    ({"positions": "nope"}, "positions", "must be numbers"),
])
def test_malformed_trajectories_are_refused_naming_the_field(lwr4, demo_doc, change, field, match):
    with pytest.raises(InvalidArgumentError, match=match) as info:
        parse_trajectory(dict(demo_doc, **change), lwr4)
    assert info.value.field == field


def test_payloads_json_or_msgpack(demo_doc):
    import msgpack

    assert decode_payload(json.dumps(demo_doc).encode()) == demo_doc
    assert decode_payload(msgpack.packb(demo_doc)) == demo_doc
    with pytest.raises(InvalidArgumentError, match="not valid JSON"):
        decode_payload(b"{nope")


def test_limit_and_start_checks(lwr4, demo_doc):
    traj = parse_trajectory(demo_doc, lwr4)
    check_limits(lwr4, traj, Reference(traj))
    assert np.abs(check_start(lwr4, traj, traj.positions[0] + 0.5 * START_TOLERANCE_RAD,
                              START_TOLERANCE_RAD)).max() == pytest.approx(0.5 * START_TOLERANCE_RAD)
    with pytest.raises(InvalidArgumentError, match="away from the arm"):
        check_start(lwr4, traj, traj.positions[0] + 2 * START_TOLERANCE_RAD, START_TOLERANCE_RAD)
    quick = parse_trajectory(dict(demo_doc, time_from_start=(np.asarray(demo_doc["time_from_start"]) / 10).tolist()),
                             lwr4)
    with pytest.raises(InvalidArgumentError, match="its limit") as info:
        check_limits(lwr4, quick, Reference(quick))
    assert info.value.field == "time_from_start"


def test_render_motion_png(lwr4, demo_doc):
    q = np.asarray(demo_doc["positions"])
    png = render_motion(lwr4, q, PAPER_GOAL_M, executed=q[::5], title="demo 0")
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000


# --- teaching ------------------------------------------------------------------------------------
TEACH_GOAL_TOL_M = 1e-3          # the recorded (measured) demonstration ends this close to the last key
REPLAY_TRACKING_TOL_RAD = 2e-3   # the measured joints of a replay stay this close to the replayed ones


def test_teach_cli_records_key_poses_into_a_demonstrations_file(lwr4, tmp_path):
    goal = np.array(PAPER_GOAL_M)
    keys = {"demonstrations": [{"label": "straight", "keys": [
        {"position": [0.0, -0.6, 0.35], "duration_s": 1.0},      # the home posture's hand orientation
        {"position": goal.tolist(), "duration_s": 0.5}]}]}
    src, out = tmp_path / "keys.json", tmp_path / "taught.npz"
    src.write_text(json.dumps(keys))
    exe = str(Path(sys.executable).with_name("atp-sim"))
    run = subprocess.run([exe, "teach", "--robot", "lwr4", "--keys", str(src), "--out", str(out)],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    demos = load_demonstrations(out, lwr4, num_waypoints=NUM_WAYPOINTS)   # what atp-train reads
    assert demos.positions.shape == (1, NUM_WAYPOINTS, lwr4.dof) and demos.labels == ("straight",)
    assert np.linalg.norm(lwr4.fk(demos.positions[0, -1]) - goal) < TEACH_GOAL_TOL_M
    np.testing.assert_allclose(demos.positions[0, 0], lwr4.home, atol=1e-3)


def test_replaying_joint_states_records_what_the_arm_did(lwr4, demo_doc, tmp_path):
    from atp.learn.demos import Demonstrations, save_demonstrations
    from atp_sim.teach import key_poses_from_doc, record
    from atp_sim.world import world

    q = np.asarray(demo_doc["positions"])
    with world(lwr4, with_objects=False) as w:
        rec, figures = record(w, q, np.asarray(demo_doc["time_from_start"]), NUM_WAYPOINTS)
    assert rec.shape == q.shape
    assert figures["tracking_max_rad"] < REPLAY_TRACKING_TOL_RAD
    np.testing.assert_allclose(rec, q, atol=REPLAY_TRACKING_TOL_RAD)   # measured joints follow the replayed ones
    assert np.linalg.norm(lwr4.fk(rec[-1]) - lwr4.fk(q[-1])) < TEACH_GOAL_TOL_M
    path = tmp_path / "replayed.csv"
    save_demonstrations(path, Demonstrations("lwr4", lwr4.joint_names, rec[None], ("replayed",)))
    np.testing.assert_allclose(load_demonstrations(path, lwr4).positions[0], rec)
    with pytest.raises(InvalidArgumentError, match="key 0") as info:
        key_poses_from_doc([{"position": [0, 0]}], np.eye(3))
    assert info.value.field == "keys[0]"

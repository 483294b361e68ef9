"""Demonstrations from rosbag2 bags written by mcap-ros2-support's writer (as `ros2 bag record` writes
MCAP): split where the arm rests, joints matched by name, the usual errors naming the bag and the topic,
and `atp-train` training a model from a bag folder."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mcap_ros2.writer import Writer

from atp.errors import DemonstrationFileError
from atp.learn.demos import load_demonstrations
from atp.learn.rosbag import (REST_TOLERANCE_RAD, bag_files, read_bag_demonstrations, rest_mask, split_at_rests)
from atp.robot.kinematics import get_robot
from atp_ros2.idl import Registry
from atp_ros2.interfaces import DEFINITIONS, JOINT_STATE

PAPER_DEMOS = Path(__file__).resolve().parents[1] / "model_store" / "demos" / "paper_grasps_lwr4.npz"
RATE_HZ = 100.0
REST_S = 0.5
HOLD_S = 0.8                  # each rest in the synthetic bags
MOTION_S = 3.0
PAUSE_S = 2.0                 # the recorder paused while the teacher brings the arm home
ENDPOINT_TOL_RAD = 2e-3       # a demonstration's ends, after the rest detection and resampling
ON_PATH_TOL_RAD = 0.01        # a resampled waypoint to the nearest recorded sample (100 Hz, joints ~1 rad/s)


@pytest.fixture(scope="module")
def lwr4():
    return get_robot("lwr4")


@pytest.fixture(scope="module")
def paper():
    with np.load(PAPER_DEMOS) as f:
        return f["positions"][:2]                      # (2, 50, 7) rad: the two bottle grasps


def recording(demos: np.ndarray) -> list[tuple[float, np.ndarray]]:
    """(time s, positions (D,)) at RATE_HZ: for each demo a rest, the motion through its waypoints over
    MOTION_S, a rest; a pause in the recording between demos."""
    out, t = [], 1.0
    for k, demo in enumerate(demos):
        if k:
            t += PAUSE_S
        s_wp = np.linspace(0, 1, len(demo))
        for _ in range(int(HOLD_S * RATE_HZ)):
            out.append((t, demo[0])); t += 1 / RATE_HZ
        for s in np.linspace(0, 1, int(MOTION_S * RATE_HZ)):
            out.append((t, np.array([np.interp(s, s_wp, demo[:, j]) for j in range(demo.shape[1])]))); t += 1 / RATE_HZ
        for _ in range(int(HOLD_S * RATE_HZ)):
            out.append((t, demo[-1])); t += 1 / RATE_HZ
    return out


def write_bag(path: Path, samples, joint_names, topic: str = "/joint_states", extra_topic: bool = True) -> Path:
    """An MCAP bag as rosbag2 writes it: JointState messages (the chain's joints reversed, plus a finger)."""
    names = list(reversed(joint_names)) + ["finger_joint"]
    with open(path, "wb") as f, Writer(f) as w:
        schema = w.register_msgdef("sensor_msgs/msg/JointState", Registry(DEFINITIONS).message_definition(JOINT_STATE))
        for i, (t, q) in enumerate(samples):
            ns = int(round(t * 1e9))
            msg = {"header": {"stamp": {"sec": ns // 10**9, "nanosec": ns % 10**9}, "frame_id": ""}, "name": names,
                   "position": [float(q[joint_names.index(n)]) if n in joint_names else 0.02 for n in names],
                   "velocity": [], "effort": []}
            w.write_message(topic, schema, msg, log_time=ns, publish_time=ns, sequence=i)
            if extra_topic and i == 0:
                other = w.register_msgdef("std_msgs/msg/String", "string data\n")
                w.write_message("/chatter", other, {"data": "hello"}, log_time=ns)
    return path


def test_split_at_rests_and_pauses():
    t = np.arange(0, 10, 0.01)
    q = np.zeros((len(t), 2))
    move1 = (t >= 1) & (t < 3)
    q[move1, 0] = (t[move1] - 1) / 2
    q[t >= 3, 0] = 1.0
    keep = (t < 4.0) | (t >= 6.0)                   # a pause of 2 s in the recording, the arm moved meanwhile
    q[t >= 6.0, 0] = 0.0
    move2 = (t >= 7) & (t < 8)
    q[move2, 1] = t[move2] - 7
    q[t >= 8, 1] = 1.0
    t, q = t[keep], q[keep]
    segs = split_at_rests(t, q, rest_s=0.5)
    assert len(segs) == 2
    (a1, b1), (a2, b2) = segs
    assert t[a1] == pytest.approx(1.0, abs=0.015) and t[b1 - 1] == pytest.approx(3.0, abs=0.015)
    assert t[a2] == pytest.approx(7.0, abs=0.015) and t[b2 - 1] == pytest.approx(8.0, abs=0.015)
    assert rest_mask(t, q, 0.5)[0] and not rest_mask(t, q, 0.5)[np.searchsorted(t, 2.0)]
    # still stretches shorter than rest_s (1 s here) do not split; the 2 s pause still does
    longer = split_at_rests(t, q, rest_s=1.5)
    assert len(longer) == 2 and t[longer[0][0]] == 0.0 and t[longer[1][0]] == 6.0


def test_a_bag_holds_two_demonstrations_matched_by_name(tmp_path, lwr4, paper):
    bag = write_bag(tmp_path / "teach.mcap", recording(paper), list(lwr4.joint_names))
    demos, labels = read_bag_demonstrations(bag, lwr4.joint_names, "/joint_states", REST_S)
    assert labels == ["teach_0", "teach_1"] and len(demos) == 2
    for got, want in zip(demos, paper):
        np.testing.assert_allclose(got[0], want[0], atol=ENDPOINT_TOL_RAD)
        np.testing.assert_allclose(got[-1], want[-1], atol=ENDPOINT_TOL_RAD)
    loaded = load_demonstrations(bag, lwr4, num_waypoints=50, topic="/joint_states", rest_s=REST_S)
    assert loaded.positions.shape == (2, 50, 7) and loaded.labels == ("teach_0", "teach_1")
    # The same paths (the rests trim the slowest first and last samples, so timing shifts a little):
    # every waypoint lies on the recorded motion.
    samples = np.array([q for _, q in recording(paper)])
    for demo in loaded.positions:
        gap = np.abs(demo[:, None, :] - samples[None, :, :]).max(axis=2).min(axis=1)
        assert gap.max() < ON_PATH_TOL_RAD


def test_a_rosbag2_folder_is_read_through_its_metadata(tmp_path, lwr4, paper):
    folder = tmp_path / "rosbag2_2026_01_01"
    folder.mkdir()
    write_bag(folder / "rosbag2_2026_01_01_0.mcap", recording(paper), list(lwr4.joint_names))
    (folder / "metadata.yaml").write_text("rosbag2_bagfile_information:\n  version: 9\n  storage_identifier: mcap\n"
                                          "  relative_file_paths:\n    - rosbag2_2026_01_01_0.mcap\n")
    assert bag_files(folder) == [folder / "rosbag2_2026_01_01_0.mcap"]
    assert load_demonstrations(folder, lwr4, num_waypoints=50).count == 2
    (folder / "metadata.yaml").write_text("rosbag2_bagfile_information:\n  storage_identifier: sqlite3\n"
                                          "  relative_file_paths: [x.db3]\n")
    with pytest.raises(DemonstrationFileError, match="storage 'sqlite3' is not read"):
        load_demonstrations(folder, lwr4, num_waypoints=50)


def test_bag_errors_name_the_bag_and_the_topic(tmp_path, lwr4, paper):
    bag = write_bag(tmp_path / "b.mcap", recording(paper), list(lwr4.joint_names))
    with pytest.raises(DemonstrationFileError, match=r"b\.mcap, topic /arm/joint_states, field 'topic': no messages on this topic; "
                                                     r"the bag's topics are \['/chatter', '/joint_states'\]"):
        load_demonstrations(bag, lwr4, num_waypoints=50, topic="/arm/joint_states")
    with pytest.raises(DemonstrationFileError, match=r"b\.mcap, topic /chatter, field 'topic': is of type 'std_msgs/msg/String'"):
        load_demonstrations(bag, lwr4, num_waypoints=50, topic="/chatter")
    still = write_bag(tmp_path / "still.mcap", [(1 + i / RATE_HZ, paper[0][0]) for i in range(300)],
                      list(lwr4.joint_names))
    with pytest.raises(DemonstrationFileError, match=rf"still\.mcap, topic /joint_states, field 'position': no motion found.*{REST_TOLERANCE_RAD}"):
        load_demonstrations(still, lwr4, num_waypoints=50)
    other = write_bag(tmp_path / "ur.mcap", [(1 + i / RATE_HZ, np.full(6, i * 1e-2)) for i in range(100)],
                      [f"ur_joint_{j}" for j in range(6)])
    with pytest.raises(DemonstrationFileError, match=r"ur\.mcap, topic /joint_states, field 'joint_names': its joints .* are not the "
                                                     r"chain's .*missing \['lwr4_joint_1'"):
        load_demonstrations(other, lwr4, num_waypoints=50)
    (tmp_path / "broken.mcap").write_bytes(b"not an mcap file")
    with pytest.raises(DemonstrationFileError, match=r"broken\.mcap, topic /joint_states: cannot read"):
        load_demonstrations(tmp_path / "broken.mcap", lwr4, num_waypoints=50)


def test_atp_train_trains_a_model_from_a_bag_folder(tmp_path, lwr4, paper):
    folder = tmp_path / "teach_bag"
    folder.mkdir()
    with np.load(PAPER_DEMOS) as f:
        four = f["positions"]
    write_bag(folder / "teach_bag_0.mcap", recording(four), list(lwr4.joint_names))
    (folder / "metadata.yaml").write_text("rosbag2_bagfile_information:\n  storage_identifier: mcap\n"
                                          "  relative_file_paths: [teach_bag_0.mcap]\n")
    store = tmp_path / "store"
    out = subprocess.run([sys.executable, "-m", "atp.cli.train", str(folder), "--topic", "/joint_states",
                          "--rest-s", str(REST_S), "--store", str(store), "--name", "bagged", "--seed", "0",
                          "--epochs", "3", "--samples", "300", "--no-pictures", "--quiet"],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    summary = json.loads(out.stdout)
    assert summary["model"] == "bagged/v1" and summary["robot"] == "lwr4"
    np.testing.assert_allclose(summary["home"], four[0, 0], atol=1e-3)
    manifest = json.loads((store / "bagged" / "v1" / "manifest.json").read_text())
    assert manifest["demonstrations"]["count"] == 4
    assert manifest["demonstrations"]["files"] == [str(folder / "teach_bag_0.mcap")]

"""Demonstration files: load and save `.npz`, `.csv` and JSON, refusing bad data with an error that
names the file, the demonstration and the field. Columns are matched to the robot's chain by joint
name (other joints, such as fingers, are dropped); demonstrations of any length are resampled to the
model's T; the demonstrations' common start is the model's home posture.

Formats (all hold N demonstrations of T waypoints of D joints, radians):
- `.npz`: `positions` (N, T, D) float, `joint_names` (D,) str, optional `labels` (N,) str, `robot` str.
  Ragged sets may instead store `positions_0`, `positions_1`, ... each (T_i, D).
- `.json`: {"robot": str, "joint_names": [D], "demonstrations": [{"label": str, "positions": [[D] x T]}]}
- `.csv`: header `demo,waypoint,<joint names...>`, one row per waypoint; optional `#robot=<name>` first line.
- rosbag2: an `.mcap` file or a rosbag2 folder (with `metadata.yaml`): the sensor_msgs/JointState messages
  of one topic, split into demonstrations where the arm rests (`atp/learn/rosbag.py`).
"""

from __future__ import annotations

import csv
import io
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from atp.constants import DEMO_LIMIT_SLACK_RAD, DEMO_START_TOLERANCE_RAD, MIN_DEMO_WAYPOINTS
from atp.errors import DemonstrationFileError, InvalidArgumentError
from atp.learn.rosbag import DEFAULT_REST_S, DEFAULT_TOPIC, is_bag
from atp.robot.kinematics import Robot


@dataclass(frozen=True)
class Demonstrations:
    """positions (N, T, D) radians; joint_names (D,); labels (N,) (for people, never for training)."""

    robot: str
    joint_names: tuple[str, ...]
    positions: np.ndarray
    labels: tuple[str, ...]
    source_lengths: tuple[int, ...] = ()     # the waypoint counts found in the files, before resampling

    @property
    def count(self) -> int:
        return self.positions.shape[0]


def _raw_from_npz(path: Path) -> tuple[str | None, list, list[np.ndarray], list]:
    with np.load(path, allow_pickle=False) as f:
        keys = set(f.files)
        robot = str(f["robot"]) if "robot" in keys else None
        names = [str(n) for n in f["joint_names"]] if "joint_names" in keys else None
        if "positions" in keys:
            arr = f["positions"]
            if arr.ndim != 3:
                raise DemonstrationFileError(str(path), f"expected shape (N, T, D), got {arr.shape}", field="positions")
            demos = [np.asarray(a, dtype=np.float64) for a in arr]
        else:
            idx = sorted(int(k.split("_")[1]) for k in keys if k.startswith("positions_"))
            if not idx:
                raise DemonstrationFileError(str(path), "no 'positions' array", field="positions")
            demos = [np.asarray(f[f"positions_{i}"], dtype=np.float64) for i in idx]
        labels = [str(x) for x in f["labels"]] if "labels" in keys else None
    return robot, names, demos, labels


def _raw_from_json(path: Path):
    try:
        doc = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise DemonstrationFileError(str(path), f"not valid JSON: {e}") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("demonstrations"), list):
        raise DemonstrationFileError(str(path), "expected an object with a 'demonstrations' list", field="demonstrations")
    demos, labels = [], []
    for i, d in enumerate(doc["demonstrations"]):
        if not isinstance(d, dict) or "positions" not in d:
            raise DemonstrationFileError(str(path), "expected an object with 'positions'", demo=i, field="positions")
        rows = d["positions"]
        if not isinstance(rows, list) or any(not isinstance(r, list) for r in rows):
            raise DemonstrationFileError(str(path), "positions must be a list of lists", demo=i, field="positions")
        lengths = {len(r) for r in rows}
        if len(lengths) > 1:
            raise DemonstrationFileError(str(path), f"waypoints of different lengths {sorted(lengths)}",
                                         demo=i, field="positions")
        try:
            demos.append(np.array(rows, dtype=np.float64).reshape(len(rows), -1))
        except (TypeError, ValueError):
            raise DemonstrationFileError(str(path), "positions must be numbers", demo=i, field="positions") from None
        labels.append(str(d.get("label", f"demo_{i}")))
    return doc.get("robot"), doc.get("joint_names"), demos, labels


def _raw_from_csv(path: Path):
    text = path.read_text()
    robot = None
    lines = text.splitlines()
    if lines and lines[0].startswith("#"):
        meta = lines.pop(0)[1:].strip()
        if meta.startswith("robot="):
            robot = meta.split("=", 1)[1].strip()
    reader = csv.reader(io.StringIO("\n".join(lines)))
    header = next(reader, None)
    if not header or header[:2] != ["demo", "waypoint"]:
        raise DemonstrationFileError(str(path), "header must start with 'demo,waypoint'", field="header")
    names = header[2:]
    rows: dict[int, list[tuple[int, list[float]]]] = {}
    for line_no, row in enumerate(reader, start=2):
        if not row:
            continue
        try:
            demo, wp = int(row[0]), int(row[1])
            values = [float(v) for v in row[2:]]
        except ValueError:
            raise DemonstrationFileError(str(path), f"line {line_no}: not a number", field="positions") from None
        if len(values) != len(names):
            raise DemonstrationFileError(str(path), f"line {line_no}: {len(values)} joint values, header names "
                                         f"{len(names)}", demo=int(row[0]), field="positions")
        rows.setdefault(demo, []).append((wp, values))
    demos = [np.array([v for _, v in sorted(rows[k])]) for k in sorted(rows)]
    return robot, names, demos, [f"demo_{k}" for k in sorted(rows)]


def resample(positions: np.ndarray, num_waypoints: int) -> np.ndarray:
    """A demonstration (N, D) rad at N waypoints -> (num_waypoints, D), equally spaced in waypoint index.

    Shape-preserving cubic (PCHIP) interpolation: smooth, and never beyond the values of the two
    waypoints it lies between, so a demonstration within the joint limits stays within them."""
    from scipy.interpolate import PchipInterpolator

    n = positions.shape[0]
    if n == num_waypoints:
        return positions.copy()
    s_old, s_new = np.linspace(0.0, 1.0, n), np.linspace(0.0, 1.0, num_waypoints)
    if n == 2:
        return positions[0] + s_new[:, None] * (positions[1] - positions[0])
    out = PchipInterpolator(s_old, positions, axis=0)(s_new)
    out[0], out[-1] = positions[0], positions[-1]
    return out


def _select_joints(path: Path, names, demos: list[np.ndarray], robot: Robot) -> list[np.ndarray]:
    """Reorder the file's joint columns into the chain's order; columns of other joints (fingers, a
    second arm) are dropped. The chain's joints must all be there."""
    if names is None:
        return demos
    names = [str(n) for n in names]
    if tuple(names) == robot.joint_names:
        return demos
    missing = [n for n in robot.joint_names if n not in names]
    if missing:
        extra = [n for n in names if n not in robot.joint_names]
        raise DemonstrationFileError(
            str(path), f"joint names {names} are not the chain's {list(robot.joint_names)} (missing {missing}"
            + (f"; not in the chain: {extra}" if extra else "") + ")", field="joint_names")
    if len(set(names)) != len(names):
        raise DemonstrationFileError(str(path), f"joint names {names} repeat a name", field="joint_names")
    cols = [names.index(n) for n in robot.joint_names]
    out = []
    for i, d in enumerate(demos):
        if d.ndim != 2 or d.shape[1] != len(names):
            raise DemonstrationFileError(str(path), f"expected {len(names)} values per waypoint (the file's joint "
                                         f"names), got shape {d.shape}", demo=i, field="positions")
        out.append(d[:, cols])
    return out


def load_demonstrations(path, robot: Robot, num_waypoints: int | None = None, topic: str = DEFAULT_TOPIC,
                        rest_s: float = DEFAULT_REST_S) -> Demonstrations:
    """Load and validate one demonstrations file for `robot`. Raises DemonstrationFileError.

    With num_waypoints, demonstrations of any length (each at least MIN_DEMO_WAYPOINTS) are resampled to
    it; without, they must all have the same length. Columns are matched to the chain by joint name.
    topic, rest_s: for a rosbag2 bag, the JointState topic and the rest (s) that splits demonstrations."""
    path = Path(path)
    if not path.is_file() and not is_bag(path):
        raise DemonstrationFileError(str(path), "no such file")
    suffix = path.suffix.lower()
    try:
        if is_bag(path):
            from atp.learn.rosbag import read_bag_demonstrations

            demos, labels = read_bag_demonstrations(path, robot.joint_names, topic, rest_s)
            robot_name, names = None, list(robot.joint_names)
        elif suffix == ".npz":
            robot_name, names, demos, labels = _raw_from_npz(path)
        elif suffix == ".json":
            robot_name, names, demos, labels = _raw_from_json(path)
        elif suffix == ".csv":
            robot_name, names, demos, labels = _raw_from_csv(path)
        else:
            raise DemonstrationFileError(str(path), f"unknown format '{suffix}', expected .npz, .csv, .json, "
                                         ".mcap or a rosbag2 folder")
    except (OSError, ValueError, KeyError) as e:
        if isinstance(e, DemonstrationFileError):
            raise
        raise DemonstrationFileError(str(path), f"cannot read: {e}") from None
    if robot_name is not None and robot_name != robot.name:
        raise DemonstrationFileError(str(path), f"recorded on robot '{robot_name}', not '{robot.name}'", field="robot")
    if not demos:
        raise DemonstrationFileError(str(path), "no demonstrations", field="positions")
    demos = _select_joints(path, names, demos, robot)
    labels = list(labels) if labels is not None else [f"demo_{i}" for i in range(len(demos))]
    for i, d in enumerate(demos):
        if d.ndim != 2 or d.shape[1] != robot.dof:
            raise DemonstrationFileError(str(path), f"expected {robot.dof} joints per waypoint, got shape {d.shape}",
                                         demo=i, field="positions")
        if d.shape[0] < MIN_DEMO_WAYPOINTS:
            raise DemonstrationFileError(str(path), f"{d.shape[0]} waypoints; at least {MIN_DEMO_WAYPOINTS} needed",
                                         demo=i, field="positions")
        bad = ~np.isfinite(d)
        if bad.any():
            t, j = np.argwhere(bad)[0]
            raise DemonstrationFileError(str(path), f"non-finite value {d[t, j]} at waypoint {t}, joint "
                                         f"{robot.joint_names[j]}", demo=i, field="positions")
        out = (d < robot.lower - DEMO_LIMIT_SLACK_RAD) | (d > robot.upper + DEMO_LIMIT_SLACK_RAD)
        if out.any():
            t, j = np.argwhere(out)[0]
            raise DemonstrationFileError(
                str(path), f"waypoint {t}, joint {robot.joint_names[j]} = {d[t, j]:.4f} rad is outside its limits "
                f"[{robot.lower[j]:.4f}, {robot.upper[j]:.4f}]", demo=i, field="positions")
    lengths = sorted({d.shape[0] for d in demos})
    if num_waypoints is not None:
        demos = [resample(np.clip(d, robot.lower, robot.upper), num_waypoints) for d in demos]
    elif len(lengths) > 1:
        raise DemonstrationFileError(str(path), f"demonstrations have different lengths {lengths} (give the "
                                     "number of waypoints to resample them to)", field="positions")
    return Demonstrations(robot=robot.name, joint_names=robot.joint_names, positions=np.stack(demos),
                          labels=tuple(labels), source_lengths=tuple(int(l) for l in lengths))


def load_many(paths, robot: Robot, num_waypoints: int | None = None, topic: str = DEFAULT_TOPIC,
              rest_s: float = DEFAULT_REST_S) -> Demonstrations:
    """Concatenate several files, in order (topic, rest_s: for bags, see load_demonstrations)."""
    sets = [load_demonstrations(p, robot, num_waypoints, topic, rest_s) for p in paths]
    lengths = {s.positions.shape[1] for s in sets}
    if len(lengths) > 1:
        raise DemonstrationFileError(", ".join(map(str, paths)), f"files have different lengths {sorted(lengths)}",
                                     field="positions")
    return Demonstrations(robot=robot.name, joint_names=robot.joint_names,
                          positions=np.concatenate([s.positions for s in sets]),
                          labels=tuple(l for s in sets for l in s.labels),
                          source_lengths=tuple(sorted({l for s in sets for l in s.source_lengths})))


def common_start(demos: Demonstrations, tolerance_rad: float = DEMO_START_TOLERANCE_RAD) -> np.ndarray:
    """The demonstrations' shared first waypoint (D,) rad: their mean, when every demonstration starts
    within tolerance_rad of it on every joint. Raises InvalidArgumentError naming the one farthest off."""
    starts = demos.positions[:, 0]
    mean = starts.mean(axis=0)
    dev = np.abs(starts - mean)
    if dev.max() > tolerance_rad:
        i, j = np.unravel_index(np.argmax(dev), dev.shape)
        raise InvalidArgumentError(
            f"the demonstrations do not share a start posture: demonstration {i} ('{demos.labels[i]}') starts "
            f"{dev[i, j]:.3f} rad from their mean start on joint {demos.joint_names[j]} (tolerance "
            f"{tolerance_rad} rad); give the plans' start posture with --home", field="home")
    return mean


def save_demonstrations(path, demos: Demonstrations) -> None:
    """Write demos in the format named by the suffix, atomically (temp file, then rename)."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    suffix = path.suffix.lower()
    if suffix == ".npz":
        with open(tmp, "wb") as f:
            np.savez(f, positions=demos.positions, joint_names=np.array(demos.joint_names),
                     labels=np.array(demos.labels), robot=np.array(demos.robot))
    elif suffix == ".json":
        doc = {"robot": demos.robot, "joint_names": list(demos.joint_names),
               "demonstrations": [{"label": l, "positions": p.tolist()} for l, p in zip(demos.labels, demos.positions)]}
        tmp.write_text(json.dumps(doc))
    elif suffix == ".csv":
        with open(tmp, "w", newline="") as f:
            f.write(f"#robot={demos.robot}\n")
            w = csv.writer(f)
            w.writerow(["demo", "waypoint", *demos.joint_names])
            for i, traj in enumerate(demos.positions):
                for t, q in enumerate(traj):
                    w.writerow([i, t, *[repr(float(v)) for v in q]])
    else:
        raise DemonstrationFileError(str(path), f"unknown format '{suffix}', expected .npz, .csv or .json")
    tmp.replace(path)

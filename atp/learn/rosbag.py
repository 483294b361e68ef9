"""Demonstrations from rosbag2 recordings: an MCAP file (`ros2 bag record`'s default storage since Iron),
or a rosbag2 folder with its `metadata.yaml`, read with the `mcap` and `mcap-ros2-support` packages.

One bag holds one or more demonstrations. The joint states of one topic (sensor_msgs/msg/JointState)
are taken in time order, their joints matched by name to the robot's chain, and split where the arm
rests: at least `rest_s` seconds with every joint within REST_TOLERANCE_RAD of where the rest began.
A pause in the recording (no message for at least `rest_s`) ends a demonstration too, so a teacher
may pause the recorder while bringing the arm back. Each demonstration runs from the last sample of
the rest before it to the first sample of the rest after it, resampled uniformly in time.

Shapes: times (N,) s; positions (N, D) rad in the chain's order.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from atp.errors import DemonstrationFileError

DEFAULT_TOPIC = "/joint_states"
DEFAULT_REST_S = 0.5
REST_TOLERANCE_RAD = 1e-3          # a joint that stays this close to where a rest began is at rest
JOINT_STATE_TYPES = ("sensor_msgs/msg/JointState", "sensor_msgs/JointState")
BAG_SUFFIXES = (".mcap",)


def is_bag(path) -> bool:
    """An MCAP file, or a folder with a rosbag2 metadata.yaml."""
    p = Path(path)
    return p.suffix.lower() in BAG_SUFFIXES or (p.is_dir() and (p / "metadata.yaml").is_file())


def bag_files(path) -> list[Path]:
    """The MCAP files of a bag: itself, or those its folder's metadata.yaml lists (in order)."""
    p = Path(path)
    if not p.is_dir():
        return [p]
    import yaml

    meta_path = p / "metadata.yaml"
    try:
        meta = yaml.safe_load(meta_path.read_text())
        info = meta["rosbag2_bagfile_information"]
        storage = info.get("storage_identifier", "")
        files = [p / f for f in info["relative_file_paths"]]
    except (OSError, yaml.YAMLError, KeyError, TypeError) as e:
        raise DemonstrationFileError(str(meta_path), f"not a rosbag2 metadata file: {type(e).__name__}: {e}") from None
    if storage != "mcap":
        raise DemonstrationFileError(str(p), f"storage '{storage}' is not read: record with `--storage mcap` (the "
                                     "default since Iron) or convert it with `ros2 bag convert`", field="storage")
    missing = [str(f) for f in files if not f.is_file()]
    if missing or not files:
        raise DemonstrationFileError(str(p), f"metadata.yaml lists files that are not there: {missing or files}")
    return files


def _read_topic(files: list[Path], where: str, topic: str) -> tuple[list[float], list[dict]]:
    """(stamps s, JointState messages as {"name", "position"}) of one topic, over the bag's files."""
    from mcap.exceptions import McapError
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    stamps, msgs, topics = [], [], set()
    for f in files:
        try:
            with open(f, "rb") as stream:
                reader = make_reader(stream, decoder_factories=[DecoderFactory()])
                summary = reader.get_summary()
                if summary is not None:
                    for ch in summary.channels.values():
                        topics.add(ch.topic)
                        schema = summary.schemas.get(ch.schema_id)
                        if ch.topic == topic and (schema is None or schema.name not in JOINT_STATE_TYPES):
                            raise DemonstrationFileError(where, f"is of type '{schema.name if schema else '?'}', "
                                                         "not sensor_msgs/msg/JointState", field="topic")
                for _, channel, message, decoded in reader.iter_decoded_messages(topics=[topic]):
                    stamp = decoded.header.stamp.sec + decoded.header.stamp.nanosec * 1e-9
                    stamps.append(stamp if stamp > 0 else message.log_time * 1e-9)
                    msgs.append({"name": list(decoded.name), "position": list(decoded.position)})
        except (McapError, OSError, ValueError, AttributeError, KeyError) as e:
            if isinstance(e, DemonstrationFileError):
                raise
            raise DemonstrationFileError(where, f"cannot read {f.name}: {type(e).__name__}: {e}") from None
    if not msgs:
        raise DemonstrationFileError(where, f"no messages on this topic; the bag's topics are {sorted(topics)}",
                                     field="topic")
    return stamps, msgs


def chain_samples(stamps, msgs, joint_names, where: str) -> tuple[np.ndarray, np.ndarray]:
    """The messages that name every chain joint -> (times (N,) s sorted, positions (N, D) in chain order).
    Messages naming none of them (another publisher's) are skipped; if none names them all, the error
    says which joints are missing."""
    times, rows, seen = [], [], set()
    for t, m in zip(stamps, msgs):
        names = m["name"]
        seen.update(names)
        if len(m["position"]) != len(names):
            raise DemonstrationFileError(where, f"a message has {len(names)} names and {len(m['position'])} "
                                         "positions", field="position")
        index = {n: i for i, n in enumerate(names)}
        if all(n in index for n in joint_names):
            times.append(t)
            rows.append([m["position"][index[n]] for n in joint_names])
    if not rows:
        missing = [n for n in joint_names if n not in seen]
        raise DemonstrationFileError(where, f"its joints {sorted(seen)} are not the chain's {list(joint_names)} "
                                     f"(missing {missing})", field="joint_names")
    order = np.argsort(np.asarray(times), kind="stable")
    return np.asarray(times, dtype=np.float64)[order], np.asarray(rows, dtype=np.float64)[order]


def rest_mask(times: np.ndarray, positions: np.ndarray, rest_s: float,
              tolerance_rad: float = REST_TOLERANCE_RAD) -> np.ndarray:
    """(N,) bool: the samples inside a rest, a run of samples lasting at least rest_s with every joint
    within tolerance_rad of the run's first sample (a run never spans a pause of rest_s or more)."""
    n = len(times)
    mask = np.zeros(n, dtype=bool)
    i = 0
    while i < n:
        j = i
        while (j + 1 < n and times[j + 1] - times[j] < rest_s
               and np.max(np.abs(positions[j + 1] - positions[i])) <= tolerance_rad):
            j += 1
        if times[j] - times[i] >= rest_s:
            mask[i:j + 1] = True
        i = j + 1
    return mask


def split_at_rests(times: np.ndarray, positions: np.ndarray, rest_s: float,
                   tolerance_rad: float = REST_TOLERANCE_RAD) -> list[tuple[int, int]]:
    """The demonstrations of one recording as index ranges [start, stop): each moving stretch between
    rests (or pauses of rest_s), with the rest sample on either side when there is one."""
    rest = rest_mask(times, positions, rest_s, tolerance_rad)
    gap_after = np.append(np.diff(times) >= rest_s, False)     # a pause between sample k and k + 1
    out, n, k = [], len(times), 0
    while k < n:
        if rest[k]:
            k += 1
            continue
        a = k
        while k + 1 < n and not rest[k + 1] and not gap_after[k]:
            k += 1
        b = k                                                    # the moving stretch is a..b
        start = a - 1 if a > 0 and rest[a - 1] and not gap_after[a - 1] else a
        stop = b + 2 if b + 1 < n and rest[b + 1] and not gap_after[b] else b + 1
        seg = positions[start:stop]
        if stop - start >= 2 and np.max(seg.max(axis=0) - seg.min(axis=0)) > tolerance_rad:
            out.append((start, stop))
        k = b + 1
    return out


def uniform_in_time(times: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """A segment (N,), (N, D) resampled to N samples equally spaced in time (linear interpolation), so
    that resampling by waypoint index later is resampling in time."""
    grid = np.linspace(times[0], times[-1], len(times))
    return np.stack([np.interp(grid, times, positions[:, j]) for j in range(positions.shape[1])], axis=1)


def read_bag_demonstrations(path, joint_names, topic: str = DEFAULT_TOPIC, rest_s: float = DEFAULT_REST_S):
    """A bag (MCAP file or rosbag2 folder) -> (demonstrations [(N_i, D) rad in chain order], labels).
    Errors are DemonstrationFileError naming the bag and the topic."""
    where = f"{path}, topic {topic}"
    if not rest_s > 0:
        raise DemonstrationFileError(where, f"rest_s must be > 0 s, got {rest_s}", field="rest_s")
    stamps, msgs = _read_topic(bag_files(path), where, topic)
    times, positions = chain_samples(stamps, msgs, tuple(joint_names), where)
    if not np.all(np.isfinite(positions)):
        raise DemonstrationFileError(where, "non-finite joint positions", field="position")
    segments = split_at_rests(times, positions, rest_s)
    if not segments:
        raise DemonstrationFileError(where, f"no motion found: the {len(times)} joint states never move more than "
                                     f"{REST_TOLERANCE_RAD} rad", field="position")
    stem = Path(path).name.split(".")[0]
    demos = [uniform_in_time(times[a:b], positions[a:b]) for a, b in segments]
    return demos, [f"{stem}_{i}" for i in range(len(demos))]

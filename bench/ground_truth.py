"""Ground truth for the generalization benchmark: what the teacher of the paper's demonstrations
(`model_store/demos/make_paper_demos.py`: key poses joined by minimum-jerk segments through IK,
`atp_sim.teach.teach_by_key_poses`) shows at other goals, style by style.

Teaching one style at one goal takes ~10 s (600 IK solves of up to 300 iterations); `teach_many` runs
the teacher's procedure for all goals at once (~2 min for 64 goals x 4 styles), and the results are
cached in an `.npz` keyed by the goals and the sources of everything the teacher runs; a cache that
does not match is recomputed.

Shapes: goals (G, 3) m; positions (S, G, T, D) rad, NaN where the teacher could not teach the style;
status (S, G) str: "ok", "unreachable" (the teacher's IK does not reach the final key pose) or
"flip" (the taught path jumps more than TEACHER_MAX_STEP_RAD between waypoints: the wrist swings
through a singularity, which no teacher would demonstrate).
"""

from __future__ import annotations

import hashlib
import importlib.util
import sys
from pathlib import Path

import numpy as np

from atp.constants import NUM_WAYPOINTS
from atp.robot.kinematics import Robot

ROOT = Path(__file__).resolve().parent.parent
TEACHER_SCRIPT = ROOT / "model_store" / "demos" / "make_paper_demos.py"
# The sources whose behaviour the ground truth depends on (a change in any invalidates the cache).
TEACHER_SOURCES = (TEACHER_SCRIPT, ROOT / "sim_harness" / "atp_sim" / "teach.py", ROOT / "atp" / "robot" / "ik.py",
                   ROOT / "atp" / "robot" / "kinematics.py")
# The stored demonstrations' largest joint step between waypoints is 0.13 rad; a wrist flip is ~3.
TEACHER_MAX_STEP_RAD = 0.5
STATUS_OK, STATUS_UNREACHABLE, STATUS_FLIP = "ok", "unreachable", "flip"


def load_teacher():
    """The teaching script as a module (it is a script, not a package)."""
    spec = importlib.util.spec_from_file_location("make_paper_demos", TEACHER_SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def cache_key(robot: Robot, goals: np.ndarray, num_waypoints: int) -> str:
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(goals, dtype=np.float64).tobytes())
    h.update(f"{robot.name}:{num_waypoints}:{TEACHER_MAX_STEP_RAD}".encode())
    for p in TEACHER_SOURCES + (Path(robot.urdf_path),):
        h.update(Path(p).read_bytes())
    return h.hexdigest()


def teach_one(robot: Robot, keys, num_waypoints: int) -> tuple[np.ndarray | None, str]:
    """One style at one goal with the teacher's own function -> (trajectory (T, D) or None, status)."""
    from atp_sim.teach import teach_by_key_poses

    try:
        traj, _ = teach_by_key_poses(robot, keys, num_waypoints)
    except RuntimeError:
        return None, STATUS_UNREACHABLE
    return _classify(traj)


def _classify(traj: np.ndarray) -> tuple[np.ndarray | None, str]:
    if np.abs(np.diff(traj, axis=0)).max() > TEACHER_MAX_STEP_RAD:
        return None, STATUS_FLIP
    return traj, STATUS_OK


def teach_many(robot: Robot, key_sets: list, num_waypoints: int) -> list[tuple[np.ndarray | None, str]]:
    """`atp_sim.teach.teach_by_key_poses` for many key sets of the same durations at once: the same
    dense Cartesian path (`cartesian_path`), the same IK solve after solve (`solve_ik_batch` is
    `solve_ik` item by item), the same sampling and final refinement; ~100x faster than one at a time
    (tests/test_generalization.py checks it against the teacher's function). -> [(traj (T, D) | None,
    status)] per key set."""
    from atp.robot.ik import solve_ik_batch
    from atp_sim.teach import DEMO_GOAL_TOL_M, KeyPose, cartesian_path

    home_pose = robot.fk_pose(robot.home)
    start = KeyPose(home_pose[:3, 3], home_pose[:3, :3], 0.0)
    paths = [cartesian_path(start, keys) for keys in key_sets]
    times = paths[0][0]
    if any(p[0].shape != times.shape or np.any(p[0] != times) for p in paths):
        raise ValueError("teach_many needs key sets with the same durations")
    positions = np.stack([p[1] for p in paths])            # (B, N, 3)
    rotations = np.stack([p[2] for p in paths])            # (B, N, 3, 3)
    b = len(key_sets)
    rest = np.broadcast_to(robot.home, (b, robot.dof))
    q = np.array(rest)
    dense = [q]
    for k in range(1, len(times)):
        q, _, _ = solve_ik_batch(robot, positions[:, k], rotations[:, k], q, rest)
        dense.append(q)
    dense = np.stack(dense, axis=1)                        # (B, N, D)
    sample_t = np.linspace(0, times[-1], num_waypoints)
    traj = np.stack([[np.interp(sample_t, times, dense[i, :, d]) for d in range(robot.dof)] for i in range(b)])
    traj = np.swapaxes(traj, 1, 2)                         # (B, T, D)
    last_p = np.stack([keys[-1].position for keys in key_sets])
    last_r = np.stack([keys[-1].rotation for keys in key_sets])
    traj[:, -1], err, _ = solve_ik_batch(robot, last_p, last_r, traj[:, -1], rest)
    traj[:, 0] = robot.home
    return [(None, STATUS_UNREACHABLE) if err[i] > DEMO_GOAL_TOL_M else _classify(traj[i]) for i in range(b)]


def ground_truth(robot: Robot, goals: np.ndarray, cache: Path | None, num_waypoints: int = NUM_WAYPOINTS,
                 log=sys.stderr) -> dict:
    """The teacher's four styles at every goal (G, 3) -> {"labels": (S,), "goals": (G, 3),
    "positions": (S, G, T, D), "status": (S, G), "seconds": float}; cached in `cache`."""
    import time

    teacher = load_teacher()
    labels = [label for label, _ in teacher.style_keys(robot, goals[0])]
    key = cache_key(robot, goals, num_waypoints)
    s, g = len(labels), len(goals)
    positions = np.full((s, g, num_waypoints, robot.dof), np.nan)
    status = np.full((s, g), "", dtype=object)
    seconds = 0.0
    if cache is not None and cache.exists():
        with np.load(cache, allow_pickle=False) as f:
            if str(f["key"]) == key:
                positions, status, seconds = f["positions"].copy(), f["status"].astype(object), float(f["seconds"])
    todo = [j for j in range(g) if any(status[i, j] == "" for i in range(s))]
    if todo:
        print(f"ground truth: teaching {len(todo)} of {g} goals x {s} styles", file=log, flush=True)
    for i in range(s):
        if not todo:
            break
        t0 = time.perf_counter()
        keys = [teacher.style_keys(robot, goals[j])[i][1] for j in todo]
        for j, (traj, st) in zip(todo, teach_many(robot, keys, num_waypoints)):
            status[i, j] = st
            if traj is not None:
                positions[i, j] = traj
        seconds += time.perf_counter() - t0
        print(f"  {labels[i]}: {sum(status[i, j] == STATUS_OK for j in todo)} of {len(todo)} taught "
              f"({time.perf_counter() - t0:.0f} s)", file=log, flush=True)
    if todo and cache is not None:
        _save(cache, key, labels, goals, positions, status, seconds)
    return {"labels": labels, "goals": goals, "positions": positions, "status": status.astype(str),
            "seconds": seconds}


def _save(cache: Path, key, labels, goals, positions, status, seconds) -> None:
    """Write atomically (temp file + rename): an interrupted run leaves the previous cache whole."""
    cache.parent.mkdir(parents=True, exist_ok=True)
    tmp = cache.with_name(cache.name + ".tmp.npz")
    np.savez_compressed(tmp, key=key, labels=np.array(labels), goals=goals, positions=positions,
                        status=status.astype(str), seconds=seconds)
    tmp.replace(cache)

"""How many kinds of motion the demonstrations show, and which demonstration is of which kind, found from
the demonstrations alone (no labels, no count from the user): `--motion-types auto`.

Demonstrations of one kind at different goals differ by how the kind bends with the goal; demonstrations
of different kinds differ in the way the hand comes. The distance between two demonstrations is therefore
taken between the hands' paths and approach axes, after moving one onto the other's goal: d(i, j) = the
RMS over waypoints of sqrt(|p_i - p_j|^2 + (L theta_ij)^2), p the hand's position, theta the angle between
the approach axes, L = APPROACH_TURN_M_PER_RAD, between demonstration i and demonstration j moved onto i's
final hand position (its last waypoint solved by IK from
its own, the change spread over the motion by M^+ as the planner's goal projection spreads it), made
symmetric by the mean of both ways. The approach axis is the hand-frame axis along which the hands move
over their last waypoints (z for the paper's arm): a turn of the hand about it (the paper's two bag
grasps, 90 degrees of wrist apart) is the same way of coming; a hand that comes tilted another way (45
degrees, the benchmark family's top and sweep kinds, whose paths alone are as close as two goals of one
kind) is not. The kinds are the clusters of single-linkage clustering on d (a kind taught at several
goals is a chain of near neighbours, not a ball), the count the one whose clusters have the largest mean
silhouette (each demonstration's (b - a) / max(a, b), a its mean distance to its own kind, b to the
nearest other kind, 0 alone in its kind). Measured in docs/results.md; why not the training objective
alone, and why not the widest gap between merge heights: docs/decisions.md.

Shapes: demos (N, T, D) rad; distances (N, N) m.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.cluster.hierarchy import fcluster, linkage
from scipy.spatial.distance import squareform

from atp.errors import InvalidArgumentError
from atp.learn.augmentation import moved_onto
from atp.robot.kinematics import Robot

MIN_KINDS = 2                 # the model has at least two codes
DEFAULT_MAX_KINDS = 8
APPROACH_TURN_M_PER_RAD = 0.5  # a turn of the hand's approach axis by theta rad counts as 0.5 theta m of hand
                               # path (10 degrees ~ 9 cm): 0.3-1.0 give the same kinds on the paper's
                               # demonstrations and the benchmark family (docs/decisions.md)
APPROACH_WAYPOINTS = 5        # the approach axis is read from the hand's motion over the last waypoints
MIN_APPROACH_M = 1e-3         # demonstrations whose hand moves less than this over them do not vote


@dataclass(frozen=True)
class Kinds:
    """The kinds found: kind (N,) of each demonstration, numbered in order of first appearance; count; the
    evidence: distances (N, N) m, merge_heights (N - 1,) m ascending, for each candidate count the mean
    silhouette that chose it, and the approach axis (3,) in the hand frame."""

    kind: tuple[int, ...]
    count: int
    distances: np.ndarray
    merge_heights: tuple[float, ...]
    silhouette_by_count: dict[int, float]
    approach_axis: tuple[float, ...]

    def to_dict(self) -> dict:
        return {"kind_of_demo": list(self.kind), "count": self.count,
                "distances_m": np.round(self.distances, 4).tolist(),
                "merge_heights_m": [round(h, 4) for h in self.merge_heights],
                "silhouette_by_count": {str(k): round(v, 4) for k, v in self.silhouette_by_count.items()},
                "approach_axis": list(self.approach_axis),
                "rule": "single linkage on the goal-aligned RMS of the hand's path and its approach axis's turn "
                        f"({APPROACH_TURN_M_PER_RAD} m per rad), the count of the largest mean silhouette"}


def approach_axis(robot: Robot, demos: np.ndarray) -> np.ndarray:
    """The hand-frame axis (3,) (a unit vector along x, y or z) most aligned with the hand's motion over the
    demonstrations' (N, T, D) last APPROACH_WAYPOINTS waypoints, by the mean of |component|; z when no
    demonstration's hand moves there."""
    pose = robot.fk_pose(demos[:, [-1 - APPROACH_WAYPOINTS, -1]])             # (N, 2, 4, 4)
    move = pose[:, 1, :3, 3] - pose[:, 0, :3, 3]
    length = np.linalg.norm(move, axis=1)
    moving = length > MIN_APPROACH_M
    axis = np.zeros(3)
    if not moving.any():
        axis[2] = 1.0
        return axis
    local = np.einsum("nji,nj->ni", pose[moving, 1, :3, :3], move[moving] / length[moving, None])
    axis[int(np.argmax(np.abs(local).mean(axis=0)))] = 1.0
    return axis


def demo_distances(robot: Robot, demos: np.ndarray, axis: np.ndarray | None = None) -> np.ndarray:
    """d (N, N) m: the mean of the RMS over waypoints of sqrt(|dp|^2 + (APPROACH_TURN_M_PER_RAD theta)^2),
    dp the hands' distance and theta the angle between their approach axes (hand frame (3,), default
    approach_axis), between demonstration i and demonstration j moved onto i's final hand position, and
    the same the other way; 0 on the diagonal."""
    n = len(demos)
    axis = approach_axis(robot, demos) if axis is None else np.asarray(axis, dtype=np.float64)
    pose = robot.fk_pose(demos)                              # (N, T, 4, 4)
    goals = pose[:, -1, :3, 3]
    ii, jj = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    ii, jj = ii.ravel(), jj.ravel()
    moved = robot.fk_pose(moved_onto(robot, demos[jj], goals[ii])[0])      # (N N, T, 4, 4)
    shift2 = np.sum((moved[..., :3, 3] - pose[ii][..., :3, 3]) ** 2, axis=-1)           # (N N, T) m^2
    cos = np.sum((moved[..., :3, :3] @ axis) * (pose[ii][..., :3, :3] @ axis), axis=-1)
    turn = np.arccos(np.clip(cos, -1.0, 1.0))                                            # (N N, T) rad
    rms = np.sqrt(np.mean(shift2 + (APPROACH_TURN_M_PER_RAD * turn) ** 2, axis=1)).reshape(n, n)
    d = 0.5 * (rms + rms.T)
    np.fill_diagonal(d, 0.0)
    return d


def mean_silhouette(dist: np.ndarray, labels: np.ndarray) -> float:
    """The mean over demonstrations of (b - a) / max(a, b): a the mean distance to the others of its kind,
    b the smallest mean distance to another kind; 0 for one alone in its kind (or when a = b = 0).
    dist (N, N), labels (N,) with at least two kinds."""
    out = np.zeros(len(dist))
    kinds = np.unique(labels)
    for i in range(len(dist)):
        same = labels == labels[i]
        same[i] = False
        if not same.any():
            continue
        a = dist[i, same].mean()
        b = min(dist[i, labels == k].mean() for k in kinds if k != labels[i])
        out[i] = 0.0 if max(a, b) == 0 else (b - a) / max(a, b)
    return float(out.mean())


def find_kinds(robot: Robot, demos: np.ndarray, max_kinds: int = DEFAULT_MAX_KINDS) -> Kinds:
    """The kinds of the demonstrations (N, T, D), N >= 3: between MIN_KINDS and min(max_kinds, N - 1) of
    them (a kind per demonstration would leave nothing to learn about the kinds)."""
    n = len(demos)
    if n < MIN_KINDS + 1:
        raise InvalidArgumentError(f"--motion-types auto needs at least {MIN_KINDS + 1} demonstrations, got {n}: "
                                   "give --motion-types N", field="motion_types")
    axis = approach_axis(robot, demos)
    dist = demo_distances(robot, demos, axis)
    tree = linkage(squareform(dist, checks=False), method="single")
    heights = np.sort(tree[:, 2])                       # (N - 1,) ascending
    top = min(max_kinds, n - 1)
    cuts = {k: fcluster(tree, t=k, criterion="maxclust") for k in range(MIN_KINDS, top + 1)}
    scores = {k: mean_silhouette(dist, labels) for k, labels in cuts.items()}
    count = max(scores, key=scores.get)                 # the fewest kinds among equal scores
    labels = cuts[count]
    order = {lab: i for i, lab in enumerate(dict.fromkeys(labels.tolist()))}
    kind = tuple(order[lab] for lab in labels.tolist())
    return Kinds(kind=kind, count=len(order), distances=dist, merge_heights=tuple(float(v) for v in heights),
                 silhouette_by_count=scores, approach_axis=tuple(float(v) for v in axis))

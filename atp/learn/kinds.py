"""How many kinds of motion the demonstrations show, and which demonstration is of which kind, found from
the demonstrations alone (no labels, no count from the user): `--motion-types auto`.

Demonstrations of one kind at different goals differ by how the kind bends with the goal; demonstrations
of different kinds differ in the way the hand comes. The distance between two demonstrations is therefore
taken between hand paths, after moving one onto the other's goal: d(i, j) = the RMS over waypoints of the
distance between demonstration i's hand and that of demonstration j moved onto i's final hand position
(its last waypoint solved by IK from its own, the change spread over the motion by M^+ as the planner's
goal projection spreads it), made symmetric by the mean of both ways. Hand paths, not joints: a turn of the hand about its approach (the paper's two bag grasps, 90 degrees
of wrist apart) is the same way of coming. The kinds are the clusters of single-linkage clustering on d (a
kind taught at several goals is a chain of near neighbours, not a ball), cut at the widest gap between
merge distances: N kinds maximizes h(N) - h(N + 1), h(N) being the distance at which N clusters merge into
N - 1 (a ratio would split two identical paths from a third 5 cm away). Measured in docs/results.md;
why not the training objective alone: docs/decisions.md.

Shapes: demos (N, T, D) rad; distances (N, N) m.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.cluster.hierarchy import fcluster, linkage
from scipy.spatial.distance import squareform

from atp.errors import InvalidArgumentError
from atp.metric import metric
from atp.robot.ik import solve_ik_batch
from atp.robot.kinematics import Robot

MIN_KINDS = 2                 # the model has at least two codes
DEFAULT_MAX_KINDS = 8


@dataclass(frozen=True)
class Kinds:
    """The kinds found: kind (N,) of each demonstration, numbered in order of first appearance; count; the
    evidence: distances (N, N) m, merge_heights (N - 1,) m ascending, and for each candidate count the gap
    h(n) - h(n + 1) (m) that chose it."""

    kind: tuple[int, ...]
    count: int
    distances: np.ndarray
    merge_heights: tuple[float, ...]
    gap_by_count: dict[int, float]

    def to_dict(self) -> dict:
        return {"kind_of_demo": list(self.kind), "count": self.count,
                "distances_m": np.round(self.distances, 4).tolist(),
                "merge_heights_m": [round(h, 4) for h in self.merge_heights],
                "gap_by_count_m": {str(k): round(v, 4) for k, v in self.gap_by_count.items()},
                "rule": "single linkage on the goal-aligned hand-path RMS, cut at the widest gap between merges"}


def moved_onto(robot: Robot, demos: np.ndarray, goals: np.ndarray) -> np.ndarray:
    """Each demonstration (B, T, D) rad moved so that its hand ends at goals (B, 3) m: the last waypoint
    by IK seeded (and held in the null space) at its own, the change dq_T spread as (M^+ e_T) dq_T, the
    start kept. -> (B, T, D) rad."""
    last = demos[:, -1]
    q_goal, _, _ = solve_ik_batch(robot, goals, None, last)
    ramp = metric(demos.shape[1]).goal_ramp()
    ramp = ramp / ramp[-1]
    return demos + ramp[None, :, None] * (q_goal - last)[:, None, :]


def demo_distances(robot: Robot, demos: np.ndarray) -> np.ndarray:
    """d (N, N) m: the mean of the hand-path RMS between demonstration i and demonstration j projected onto
    i's final hand position, and the same the other way; 0 on the diagonal."""
    n = len(demos)
    hands = robot.fk(demos)                                  # (N, T, 3)
    goals = hands[:, -1]
    ii, jj = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    ii, jj = ii.ravel(), jj.ravel()
    moved = moved_onto(robot, demos[jj], goals[ii])
    gap = np.linalg.norm(robot.fk(moved) - hands[ii], axis=-1)          # (N N, T)
    rms = np.sqrt(np.mean(gap**2, axis=1)).reshape(n, n)
    d = 0.5 * (rms + rms.T)
    np.fill_diagonal(d, 0.0)
    return d


def find_kinds(robot: Robot, demos: np.ndarray, max_kinds: int = DEFAULT_MAX_KINDS) -> Kinds:
    """The kinds of the demonstrations (N, T, D), N >= 3: between MIN_KINDS and min(max_kinds, N - 1) of
    them (a kind per demonstration would leave nothing to learn about the kinds)."""
    n = len(demos)
    if n < MIN_KINDS + 1:
        raise InvalidArgumentError(f"--motion-types auto needs at least {MIN_KINDS + 1} demonstrations, got {n}: "
                                   "give --motion-types N", field="motion_types")
    dist = demo_distances(robot, demos)
    tree = linkage(squareform(dist, checks=False), method="single")
    heights = np.sort(tree[:, 2])                       # (N - 1,) ascending
    # h(k): the merge that takes k clusters to k - 1 is the (N - k)-th smallest (0-based)
    h = {k: float(heights[n - k]) for k in range(2, n + 1)}
    top = min(max_kinds, n - 1)
    gaps = {k: h[k] - h[k + 1] for k in range(MIN_KINDS, top + 1)}
    count = max(gaps, key=gaps.get)
    labels = fcluster(tree, t=count, criterion="maxclust")
    order = {lab: i for i, lab in enumerate(dict.fromkeys(labels.tolist()))}
    kind = tuple(order[lab] for lab in labels.tolist())
    return Kinds(kind=kind, count=len(order), distances=dist, merge_heights=tuple(float(v) for v in heights),
                 gap_by_count=gaps)

"""Sampling-based motions around obstacles: RRT-Connect in joint space with the planner's arm model.

The avoidance of atp/plan/avoidance.py is local: it bends the decoded motion (and motions bent onto other
final postures). When none of those comes out clear, a path from a bidirectional RRT (RRT-Connect,
Kuffner and LaValle 2000) between the start and a set of collision-free goal postures gives it one more
start, far from the taught style but clear: the avoidance then iterates it like any other track (goal,
limits, via points and the swept certification as always). The same functions, with a much larger
budget, are the benchmark's feasibility check (bench/scene_feasibility.py).

Every edge is certified as the planner certifies a plan (atp.plan.clearance.excess: spheres, clearance, the
swept margin between configurations) after subdividing it so that no joint moves more than
EDGE_STEP_RAD. Deterministic for a given seed and budget (counted in extensions, not seconds).

The escalation (atp/plan/starts.py, escalated_start) uses the same search with a larger budget, goal
postures from many uniform IK seeds (clear_goal_postures), and puts the path's T waypoints where the arm
has room (place_by_clearance): the planner certifies T waypoints with the swept margin of their steps,
which an RRT path hugging an obstacle only keeps when the steps there are short.

Shapes: q (K, D) rad; path (N, D) rad; goal (3,) m.
"""

from __future__ import annotations

import time

import numpy as np

from atp.plan.clearance import ARC_FACTOR, BatchObstacles, evaluate, excess, subdivide
from atp.robot.ik import REACH_ITERATIONS, reach_batch
from atp.robot.kinematics import Robot
from atp.robot.orientation import HandOrientation
from atp.robot.spheres import ArmSpheres

EDGE_STEP_RAD = 0.04          # largest joint change between two checked configurations of an edge
EXTEND_STEP_RAD = 0.4         # RRT's largest step (joint-space Euclidean)
FINE_STEP_RAD = 0.01          # the polyline's sampling when placing the waypoints by clearance
PLACEMENT_FLOOR_M = 1e-4      # slack below this counts as this (a sample at the certificate's edge)


class SceneCheck:
    """The planner's sphere model and certification against one item's obstacles; lower, upper (D,) the
    joint range allowed (the limits less the planner's margin). `checks` counts configurations checked."""

    def __init__(self, robot: Robot, arm: ArmSpheres, obstacles: list, clearance: float, lower: np.ndarray,
                 upper: np.ndarray):
        self.robot, self.arm = robot, arm
        self.batch = BatchObstacles.of([list(obstacles)])
        self.clearance = float(clearance)
        self.lower, self.upper = np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64)
        self.checks = 0

    def configs_free(self, q: np.ndarray) -> np.ndarray:
        """q (K, D) -> (K,) bool: every sphere keeps the clearance at that configuration."""
        k = len(q)
        if k == 0:
            return np.zeros(0, dtype=bool)
        min_e, _, _ = excess(self.robot, self.arm, self.batch, np.zeros(k, dtype=int), np.full(k, self.clearance),
                             q[:, None, :], stop_below=0.0)
        self.checks += k
        return ~(min_e < 0)

    def trajectory_free(self, xi: np.ndarray) -> bool:
        """The joint-linear motion through the configurations xi (N, D), certified with swept margins."""
        min_e, _, _ = excess(self.robot, self.arm, self.batch, np.zeros(1, dtype=int), np.array([self.clearance]),
                             xi[None], stop_below=0.0)
        self.checks += len(xi)
        return not bool(min_e[0] < 0)

    def motion_free(self, q: np.ndarray) -> bool:
        """trajectory_free on the polyline through q (N, D), subdivided to EDGE_STEP_RAD per joint."""
        return self.trajectory_free(subdivide(q, EDGE_STEP_RAD))


def goal_configurations(robot: Robot, check: SceneCheck, goal: np.ndarray, orientation: HandOrientation | None,
                        seeds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Damped least-squares IK for the goal position (and the hand orientation's target, if any) from
    seeds (K, D) within the allowed range -> (the configurations that reach it (R, D), those of them that
    keep the clearance (G, D))."""
    q = reach_batch(robot, goal, orientation, seeds, check.lower, check.upper)
    return q, q[check.configs_free(q)]


def _steer(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    d = b - a
    n = float(np.linalg.norm(d))
    return b if n <= EXTEND_STEP_RAD else a + d * (EXTEND_STEP_RAD / n)


class _Tree:
    def __init__(self, roots: np.ndarray):
        self.nodes = np.array(roots, dtype=np.float64)
        self.parent = [-1] * len(roots)

    def add(self, q: np.ndarray, parent: int) -> int:
        self.nodes = np.vstack([self.nodes, q[None]])
        self.parent.append(parent)
        return len(self.parent) - 1

    def nearest(self, q: np.ndarray) -> int:
        d = self.nodes - q
        return int(np.argmin((d * d).sum(axis=1)))

    def path_to_root(self, k: int) -> list:
        out = []
        while k >= 0:
            out.append(self.nodes[k])
            k = self.parent[k]
        return out


def rrt_connect(check: SceneCheck, start: np.ndarray, goals: np.ndarray, rng: np.random.Generator,
                max_extensions: int | None = None, seconds: float | None = None) -> np.ndarray | None:
    """A certified joint-space path (N, D) from start (D,) to one of goals (G, D) (the goal tree is a
    forest rooted at all of them), or None when the budget (extensions of the start or goal tree, and/or
    seconds) runs out."""
    if len(goals) == 0:
        return None
    direct = [g for g in goals[:4] if check.motion_free(np.stack([start, g]))]
    if direct:
        return np.stack([start, direct[0]])
    ta, tb = _Tree(start[None]), _Tree(goals)
    a_is_start = True
    t_end = None if seconds is None else time.perf_counter() + seconds
    count = 0
    while (max_extensions is None or count < max_extensions) and (t_end is None or time.perf_counter() < t_end):
        count += 1
        target = rng.uniform(check.lower, check.upper)
        k = ta.nearest(target)
        new = _steer(ta.nodes[k], target)
        if check.motion_free(np.stack([ta.nodes[k], new])):
            ka = ta.add(new, k)
            # connect: the other tree grows towards the new node until it gets there or is blocked
            kb = tb.nearest(new)
            while True:
                nxt = _steer(tb.nodes[kb], new)
                if not check.motion_free(np.stack([tb.nodes[kb], nxt])):
                    break
                kb = tb.add(nxt, kb)
                if np.array_equal(nxt, new):
                    pa, pb = ta.path_to_root(ka)[::-1], tb.path_to_root(kb)[1:]
                    path = np.array(pa + pb)
                    return path if a_is_start else path[::-1]
        ta, tb, a_is_start = tb, ta, not a_is_start
    return None


def shortcut(check: SceneCheck, path: np.ndarray, rng: np.random.Generator, tries: int) -> np.ndarray:
    """Random shortcuts of path (N, D), each certified: two vertices joined directly when that is clear."""
    path = list(path)
    for _ in range(tries):
        if len(path) < 3:
            break
        i, j = sorted(rng.choice(len(path), 2, replace=False))
        if j - i >= 2 and check.motion_free(np.stack([path[i], path[j]])):
            path = path[:i + 1] + path[j:]
    return np.array(path)


def resample(path: np.ndarray, count: int) -> np.ndarray:
    """count configurations equally spaced along the joint-space polyline path (N, D) -> (count, D)."""
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    u = np.linspace(0.0, s[-1], count)
    return np.stack([np.interp(u, s, path[:, d]) for d in range(path.shape[1])], axis=1)


def clear_goal_postures(robot: Robot, check: SceneCheck, goal: np.ndarray, orientation: HandOrientation | None,
                        rng: np.random.Generator, max_seeds: int, chunk: int, enough: int,
                        iterations: int = REACH_ITERATIONS) -> tuple[np.ndarray, int, np.ndarray]:
    """Collision-free postures of the arm with the hand at the goal, by IK from seeds uniform over the
    allowed joint range, chunk at a time, until `enough` are found or max_seeds are spent.
    -> (the clear postures (G, D), how many IK solutions were checked, and for each obstacle of the
    scene how many of those solutions it was the closest (most penetrated) obstacle of (O,))."""
    dof = robot.dof
    found: list[np.ndarray] = []
    solutions = 0
    blocking = np.zeros(check.batch.per_item, dtype=int)
    spent = 0
    while spent < max_seeds and sum(len(g) for g in found) < enough:
        n = min(chunk, max_seeds - spent)
        spent += n
        q = reach_batch(robot, goal, orientation, rng.uniform(check.lower, check.upper, size=(n, dof)),
                         check.lower, check.upper, iterations)
        if len(q) == 0:
            continue
        min_e, worst, _ = excess(robot, check.arm, check.batch, np.zeros(len(q), dtype=int),
                                 np.full(len(q), check.clearance), q[:, None, :])
        check.checks += len(q)
        solutions += len(q)
        hit = min_e < 0
        blocking += np.bincount(worst[hit], minlength=len(blocking))[:len(blocking)]
        found.append(q[~hit])
    return np.concatenate(found) if found else np.zeros((0, dof)), solutions, blocking


def resample_through(path: np.ndarray, count: int) -> np.ndarray:
    """count configurations along the joint-space polyline path (N, D) that keep its vertices (so the
    joint-linear motion through them is the polyline itself, certified edge by edge, instead of cutting
    its corners): the count - 1 intervals shared among the N - 1 edges by length (at least one each,
    largest remainders first), equally spaced within an edge -> (count, D). Needs N <= count; otherwise
    resample's equal spacing."""
    edges = len(path) - 1
    if edges < 1 or edges > count - 1:
        return resample(path, count)
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    spare = count - 1 - edges
    share = seg / max(seg.sum(), 1e-300) * spare
    extra = np.floor(share).astype(int)
    left = spare - int(extra.sum())
    extra[np.argsort(-(share - extra), kind="stable")[:left]] += 1
    pieces = [path[:1]]
    for a, b, n in zip(path[:-1], path[1:], extra + 1):
        pieces.append(a + (np.arange(1, n + 1)[:, None] / n) * (b - a))
    return np.concatenate(pieces)



def place_by_clearance(check: SceneCheck, path: np.ndarray, count: int) -> np.ndarray:
    """count configurations along the certified polyline path (N, D), its vertices among them (N <= count,
    else resample_through), spaced by the room the arm has: the planner certifies waypoint n when every
    sphere keeps its clearance plus half the chord its centre travels to the neighbouring waypoints, so
    where a sphere moving at v m/rad passes with slack e (m) the step there can be at most ~2 e / v.
    The density 1 / that step (at FINE_STEP_RAD samples; v from the samples' centres) is integrated along
    the polyline; each edge gets intervals by its share (at least one, largest remainders first) and
    places them at equal increments of the density within it. -> (count, D)."""
    edges = len(path) - 1
    if edges < 1 or edges > count - 1:
        return resample_through(path, count)
    fine, edge_of = [path[:1]], [0]
    for k, (a, b) in enumerate(zip(path[:-1], path[1:])):
        n = max(1, int(np.ceil(np.abs(b - a).max() / FINE_STEP_RAD)))
        fine.append(a + (np.arange(1, n + 1)[:, None] / n) * (b - a))
        edge_of.extend([k] * n)
    q = np.concatenate(fine)                                                 # (F, D)
    edge_of = np.array(edge_of)
    du = np.linalg.norm(np.diff(q, axis=0), axis=1)                          # (F - 1,) rad
    centers = check.arm.world_centers(check.robot.chain.joint_transforms(q))  # (F, S, 3)
    speed = np.linalg.norm(np.diff(centers, axis=0), axis=-1) / np.maximum(du, 1e-300)[:, None]   # (F - 1, S)
    c = evaluate(check.robot, check.arm, check.batch, np.zeros(len(q), dtype=int), np.full(len(q), check.clearance),
                 q[:, None, :], buffer_m=1.0)
    slack = np.full((len(q), check.arm.count), np.inf)                      # (F, S): e with no swept margin
    np.minimum.at(slack, (c.b, c.s), c.e)
    slack = np.maximum(np.minimum(slack[:-1], slack[1:]), PLACEMENT_FLOOR_M)                  # (F - 1, S)
    density = (ARC_FACTOR * speed / (2.0 * slack)).max(axis=1) * du        # intervals needed per fine step
    density = np.maximum(density, 1e-9)
    per_edge = np.bincount(edge_of[1:], weights=density, minlength=edges)
    spare = count - 1 - edges
    share = per_edge / per_edge.sum() * spare
    extra = np.floor(share).astype(int)
    left = spare - int(extra.sum())
    extra[np.argsort(-(share - extra), kind="stable")[:left]] += 1
    out = [path[:1]]
    for k in range(edges):
        sel = np.flatnonzero(edge_of[1:] == k)                               # fine steps of edge k
        cum = np.concatenate([[0.0], np.cumsum(density[sel])])
        pts = np.concatenate([q[sel[:1]], q[sel + 1]])                       # the edge's fine samples
        u = np.linspace(0.0, cum[-1], extra[k] + 2)[1:]
        idx = np.clip(np.searchsorted(cum, u, side="right") - 1, 0, len(sel) - 1)
        f = ((u - cum[idx]) / np.maximum(cum[idx + 1] - cum[idx], 1e-300))[:, None]
        step = pts[idx] + f * (pts[idx + 1] - pts[idx])
        step[-1] = path[k + 1]
        out.append(step)
    return np.concatenate(out)

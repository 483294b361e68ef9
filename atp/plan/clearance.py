"""The arm against obstacles: how close the arm model comes to them over a motion, certified.

The arm is its sphere model (atp/robot/spheres.py), checked along the swept motion: every waypoint and
SUBSAMPLES - 1 configurations between each two (joint-space linear interpolation, what the simulator's
spline follows to ~1e-4 rad for these plans), N = (T - 1) SUBSAMPLES + 1 configurations in all,
q_n = sum_t W[n, t] xi_t. For sphere s at configuration n and obstacle o, the excess clearance is

    e = sd_o(c_s(q_n)) - rho_s - clearance - m_ns,   m_ns = ARC_FACTOR * max(adjacent chords of c_s) / 2

and e >= 0 everywhere certifies the whole motion: between two samples a centre travels at most the arc
A (~ the chord), and sd is 1-Lipschitz, so no point of the interval comes closer than min(d) - A/2.

Used by the avoidance (atp/plan/avoidance.py: the near pairs and their normals, each iteration), by the
sampling-based starts (atp/plan/sampling.py: certified edges) and by the planner (a motion that is not
projected). The signed distances and the pairs are compiled kernels (atp/kernels/collision.py).

Shapes: xi (B, T, D) rad; N configurations; S spheres; O obstacles (padded per batch); K near pairs.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property, lru_cache

import numpy as np

from atp.kernels import chain as chain_kernels
from atp.kernels import collision as kernels
from atp.kernels import parallel as parallel_kernels
from atp.plan.obstacles import PackedObstacles, pack, signed_distance
from atp.robot.kinematics import Robot
from atp.robot.spheres import ArmSpheres

# Configurations checked per waypoint interval: 1 checks the waypoints with each sphere swept over half
# the chord to its neighbours (measured on 60 one-obstacle scenes: 57 plans against 58 with 2, in 0.7x
# the time).
SUBSAMPLES = 1
ARC_FACTOR = 1.01               # arc length / chord of a sphere centre between two samples, bounded
BUFFER_M = 0.03                 # CHOMP's epsilon: pairs this far beyond the clearance are near (the cost's reach)
# The swept margin bounds a centre's path between two samples by ARC_FACTOR times its chord: true for
# small joint steps (one joint turning 0.2 rad: arc / chord = 1.0017), not for large ones (a 1.4 rad step
# of a shoulder joint: the arm sweeps far outside the chord's margin). A trajectory with a waypoint step
# above CERTIFIED_STEP_RAD in any joint is certified on its polyline subdivided to FINE_STEP_RAD per joint.
CERTIFIED_STEP_RAD = 0.2
FINE_STEP_RAD = 0.04


@lru_cache(maxsize=8)
def interpolation(num_waypoints: int, subsamples: int = SUBSAMPLES) -> np.ndarray:
    """W (N, T): configuration n = sum_t W[n, t] xi_t, N = (T - 1) subsamples + 1."""
    t = num_waypoints
    n = (t - 1) * subsamples + 1
    w = np.zeros((n, t))
    for i in range(n):
        seg, k = divmod(i, subsamples)
        if seg == t - 1:
            w[i, t - 1] = 1.0
        else:
            f = k / subsamples
            w[i, seg], w[i, seg + 1] = 1.0 - f, f
    w.setflags(write=False)
    return w


def swept_configurations(xi: np.ndarray, subsamples: int = SUBSAMPLES) -> np.ndarray:
    """The configurations checked along trajectories xi (B, T, D): q_n = sum_t W[n, t] xi_t -> (B, N, D)
    (xi itself for 1 subsample, W = I)."""
    w = interpolation(xi.shape[1], subsamples)
    return xi if w.shape[0] == xi.shape[1] else w @ xi


@dataclass
class Contacts:
    """The near pairs of one evaluation of a batch. Each pair k: item b, configuration n, sphere s,
    obstacle o (index into the item's obstacles); e (m); pts (K, 3) the sphere centre; normal (K, 3) the
    unit gradient of sd there; origins, axes (B N, D, 3) the joints' origins and axes in the base frame of
    every configuration."""

    b: np.ndarray
    n: np.ndarray
    s: np.ndarray
    o: np.ndarray
    e: np.ndarray
    pts: np.ndarray
    normal: np.ndarray
    min_e: np.ndarray          # (B,) smallest e of the item (inf if nothing near)
    worst: np.ndarray          # (B,) obstacle of the smallest e (-1 if nothing near)
    bound_e: np.ndarray        # (B,) when nothing is near: a lower bound of every e (bounding spheres, >= buffer)
    n_cfg: int
    robot: Robot = field(repr=False)
    arm: ArmSpheres = field(repr=False)
    origins: np.ndarray = field(repr=False)
    axes: np.ndarray = field(repr=False)

    def jtv_of(self, sel: np.ndarray) -> np.ndarray:
        """J_s(q_n)^T normal of the pairs sel (R,) -> (R, D): how each joint moves the pair's distance,
        (a_i x (c - o_i)) . g for the joints before the sphere's frame, 0 after."""
        return kernels.distance_jacobians(self.b, self.n, self.s, self.pts, self.normal, self.arm.joint, self.origins,
                                          self.axes, self.n_cfg, np.asarray(sel, dtype=np.int64))

    @cached_property
    def jtv(self) -> np.ndarray:
        """jtv_of every pair (K, D)."""
        return self.jtv_of(np.arange(len(self.b)))


@dataclass(frozen=True)
class BatchObstacles:
    """The obstacles of B items, padded to per_item (O) each: packed (B O rows; item b's obstacle o is row
    b O + o)."""

    packed: PackedObstacles
    per_item: int

    @classmethod
    def of(cls, obstacles: list) -> "BatchObstacles":
        pad = max(1, max(len(o) for o in obstacles))
        items = [pack(o, pad_to=pad) for o in obstacles]
        if len(items) == 1:
            return cls(items[0], pad)
        packed = PackedObstacles(*(np.concatenate([getattr(o, f) for o in items]) for f in
                                   ("center", "rot", "half", "rounding", "cylinder", "bound")))
        return cls(packed, pad)


def evaluate(robot: Robot, arm: ArmSpheres, obstacles: BatchObstacles, items: np.ndarray, clearance: np.ndarray,
             xi: np.ndarray, buffer_m: float = BUFFER_M, subsamples: int | None = None) -> Contacts:
    """The pairs with e < buffer_m over the swept motion of xi (B, T, D), the trajectories of the batch's
    items (B,) (indices into `obstacles`), with their normals; clearance (B,) m."""
    b, t_count, dof = xi.shape
    q = swept_configurations(xi, subsamples or SUBSAMPLES)
    n_cfg = q.shape[1]
    chain = robot.chain
    acc, origins, axes = chain_kernels.joint_transforms(np.ascontiguousarray(q, dtype=np.float64).reshape(-1, dof),
                                                  chain._base, chain._sin_part, chain._cos_part, chain.axes)
    centers = kernels.sphere_centers(acc, arm.joint, arm.centers).reshape(b, n_cfg, arm.count, 3)
    members, g_start, g_frame, g_local, g_radius = arm.groups
    g_centers = kernels.sphere_centers(acc, g_frame, g_local).reshape(b, n_cfg, len(g_radius), 3)
    per = obstacles.per_item
    bi, ni, si, oi, e, pts, normal, min_e, worst, bound_e = kernels.near_pairs(
        centers, arm.radii, g_centers, g_radius, members, g_start, obstacles.packed.table, obstacles.packed.bound,
        np.asarray(items, dtype=np.int64) * per, per, np.asarray(clearance, dtype=np.float64), float(buffer_m),
        ARC_FACTOR / 2)
    return Contacts(bi, ni, si, oi, e, pts, normal, min_e, worst, bound_e, n_cfg, robot, arm, origins, axes)


def excess(robot: Robot, arm: ArmSpheres, obstacles: BatchObstacles, items: np.ndarray, clearance: np.ndarray,
           xi: np.ndarray, buffer_m: float = 0.0,
           stop_below: float = -np.inf) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """evaluate's (min_e, worst, bound_e) of xi (B, T, D) without its pairs, the signed distances that cannot
    be the smallest skipped (collision_kernels.min_excess; over the threads): for checks and rankings.
    stop_below = 0 stops a trajectory at its first e < 0 (then min_e < 0 says it collides, not by how much)."""
    q = swept_configurations(xi)
    chain = robot.chain
    members, g_start, g_frame, g_local, g_radius = arm.groups
    per = obstacles.per_item
    return parallel_kernels.min_excess(
        np.ascontiguousarray(q, dtype=np.float64), chain._base, chain._sin_part, chain._cos_part, chain.axes,
        arm.joint, arm.centers, arm.radii, members, g_start, g_frame, g_local, g_radius, obstacles.packed.table,
        obstacles.packed.bound, np.asarray(items, dtype=np.int64) * per, per, np.asarray(clearance, dtype=np.float64),
        float(buffer_m), ARC_FACTOR / 2, float(stop_below))


def goal_inside(obstacles, goal: np.ndarray, clearance: float) -> int | None:
    """Index of the first obstacle whose clearance zone holds the goal point (3,), or None."""
    packed = pack(obstacles)
    sd, _ = signed_distance(packed, np.broadcast_to(goal, (len(obstacles), 3)), np.arange(len(obstacles)),
                            with_gradient=False)
    inside = np.flatnonzero(sd < clearance)
    return int(inside[0]) if len(inside) else None


def certified_clearance(robot: Robot, arm: ArmSpheres, xi: np.ndarray, obstacles: list, clearance: np.ndarray,
                        buffer_m: float = BUFFER_M) -> tuple[np.ndarray, np.ndarray]:
    """For trajectories xi (B, T, D) (B = 1 for a single configuration row too) -> (the certified smallest
    distance to any obstacle over the motion (B,) m, the closest obstacle (B,), -1 if none near); a
    trajectory with a waypoint step above CERTIFIED_STEP_RAD is certified on its subdivided polyline too."""
    batch = BatchObstacles.of(obstacles)
    clearance = np.asarray(clearance, dtype=np.float64)
    c = evaluate(robot, arm, batch, np.arange(len(obstacles)), clearance, xi, buffer_m=buffer_m)
    dist = np.where(np.isfinite(c.min_e), c.min_e + clearance, c.bound_e + clearance)
    worst = c.worst.copy()
    for b in range(xi.shape[0]):
        if xi.shape[1] < 2 or np.abs(np.diff(xi[b], axis=0)).max() <= CERTIFIED_STEP_RAD:
            continue
        f = evaluate(robot, arm, batch, np.array([b]), clearance[b:b + 1], subdivide(xi[b])[None], buffer_m=buffer_m)
        fine = float(f.min_e[0] if np.isfinite(f.min_e[0]) else f.bound_e[0]) + clearance[b]
        if fine < dist[b]:
            dist[b] = fine
            worst[b] = f.worst[0] if f.worst[0] >= 0 else worst[b]
    return dist, worst


def clearance_value(min_e: float, bound_e: float, clearance: float) -> float:
    """The certified smallest distance (m): from the smallest excess clearance of the near pairs, or
    from the bounding-sphere bound when nothing came near."""
    return float((min_e if np.isfinite(min_e) else bound_e) + clearance)


def subdivide(q: np.ndarray, step: float = FINE_STEP_RAD) -> np.ndarray:
    """The polyline through q (N, D) with points added so that no joint moves more than step between two."""
    pieces = [q[:1]]
    for a, b in zip(q[:-1], q[1:]):
        n = max(1, int(np.ceil(np.abs(b - a).max() / step)))
        pieces.append(a + (np.arange(1, n + 1)[:, None] / n) * (b - a))
    return np.concatenate(pieces)


def fine_excess(robot: Robot, arm: ArmSpheres, obstacles: BatchObstacles, item: int, clearance: float,
                xi: np.ndarray) -> float | None:
    """The smallest excess clearance (m) of the trajectory xi (T, D) checked on its polyline subdivided to
    FINE_STEP_RAD per joint, when a waypoint step exceeds CERTIFIED_STEP_RAD (else None: the waypoints'
    swept margins certify it)."""
    if np.abs(np.diff(xi, axis=0)).max() <= CERTIFIED_STEP_RAD:
        return None
    min_e, _, bound_e = excess(robot, arm, obstacles, np.array([item]), np.array([clearance]), subdivide(xi)[None])
    return float(min_e[0] if np.isfinite(min_e[0]) else bound_e[0])


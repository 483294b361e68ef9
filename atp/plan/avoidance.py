"""Collision-free projection: the CHOMP obstacle cost and linearised clearance constraints, combined with
the constraint projection of atp/plan/projection.py.

The arm is its sphere model (atp/robot/spheres.py), checked along the swept motion: every waypoint and
SUBSAMPLES - 1 configurations between each two (joint-space linear interpolation, what the simulator's
spline follows to ~1e-4 rad for these plans), N = (T - 1) SUBSAMPLES + 1 configurations in all,
q_n = sum_t W[n, t] xi_t. For sphere s at configuration n and obstacle o, the excess clearance is

    e = sd_o(c_s(q_n)) - rho_s - clearance - m_ns,   m_ns = ARC_FACTOR * max(adjacent chords of c_s) / 2

and e >= 0 everywhere certifies the whole motion: between two samples a centre travels at most the arc
A (~ the chord), and sd is 1-Lipschitz, so no point of the interval comes closer than min(d) - A/2.

One iteration, from the covariant projection's update (start fixed, A = K (x) I):

    dxi_cost = -eta A^-1 grad F,    F = sum_{n, s} c(e_ns)  (CHOMP's hinge: -e + eps/2 below 0,
                                                             (e - eps)^2 / (2 eps) up to eps)
    dxi = dxi_cost + A^-1 C^T (C A^-1 C^T)^-1 (r - C dxi_cost)

with rows C for the goal, held orientation, via points, active joint limits (as in projection.py) and,
for each obstacle and each run of configurations inside it, the deepest pair pinned at e = target
(`n^T J_s(q_n) sum_t W[n, t] dxi_t = target - e`). The cost pushes every sphere in the buffer zone out
at once, smoothly; the rows guarantee that penetrations shrink at Gauss-Newton speed while the goal
and the other constraints hold. A trajectory is returned only when, evaluated as it is returned, the
goal, orientation, via points and limits are within tolerance and every e >= 0.

Several trajectories (tracks) per item are iterated together in one batch: the item's own, then, when
that is stuck, the same motion bent onto other final postures of the arm at the goal, smooth-noise
restarts, and as a last resort a sampling-based path (atp/plan/sampling.py); an item that would still be
refused gets one escalation (many more goal postures, a larger search; see `escalated_start`); see `avoid`.

The inner loop (the evaluation's near pairs and signed distances, the cost gradient, the collision and
joint-limit rows, the covariant update, the goal polish, the goal-posture IK) runs in compiled kernels
(atp/kernels/collision.py, atp/kernels/chain.py, numba); this module keeps the bookkeeping of tracks and
stages. `warm_up` compiles them ahead of a first request.

Shapes: xi (B, T, D) rad; N configurations; S spheres; O obstacles (padded per batch).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property, lru_cache

import numpy as np

from atp.kernels import chain as chain_kernels
from atp.kernels import collision as kernels
from atp.kernels import parallel as parallel_kernels
from atp.kernels import timing as timing_kernels
from atp.robot.spheres import ArmGeometryError, ArmSpheres, arm_spheres
from atp.errors import InfeasibleConstraintsError, UnreachableGoalError
from atp.robot.ik import reach_batch
from atp.robot.kinematics import Robot
from atp.metric import metric
from atp.plan.obstacles import PackedObstacles, pack, signed_distance
from atp.plan.projection import PSEUDO_INVERSE_DAMPING, Rows, constraint_rows

# Configurations checked per waypoint interval: 1 checks the waypoints with each sphere swept over half
# the chord to its neighbours (measured on 60 one-obstacle scenes: 57 plans against 58 with 2, in 0.7x
# the time).
SUBSAMPLES = 1
ARC_FACTOR = 1.01               # arc length / chord of a sphere centre between two samples, bounded
BUFFER_M = 0.03                 # CHOMP's epsilon: the cost acts this far beyond the clearance
# Other buffers, measured and not adopted (bench.avoidance_variants, 4 rounds, against 0.03 m;
# bench/results/avoidance_buffer_seed*.json):
# - 0.015 m: per-scene time 0.97-0.98x in seeds 0-3, p50 -3 to -8 % in three of them (+2 % in seed 2);
#   but seed 2 refused one more plan (its scene 47: 5.5 ms planned with 0.03, refused after 426 ms).
# - 0.02 m: 0.97-0.99x, the same refusals, p50 within +-2 % (the target's figure does not move).
# - 0.01 and 0.0075 m (seed 0): mean +19 % and +2 %, more plans from the sampled last resort (15, 14
#   against 12). 0.04 m: 1.01x.
TARGET_M = 0.003                # a pinned penetration is pushed to this excess clearance
CHOMP_STEP = 0.01               # eta, rad^2 / m: the cost's covariant gradient step
CHOMP_MAX_STEP_RAD = 0.05       # the cost step's largest joint change
MAX_ITERATIONS = 40             # of the first track
# Added to the diagonal of the collision rows' Gram matrix (m^2): rows that fight each other (an arm
# between two obstacles) give a compromise instead of a huge step (measured: 25 % faster, as many found).
COLLISION_DAMPING = 1e-3
RESTART_AFTER = 10              # iterations of the first track before restarts join it
RESTARTS = 8
RESTART_BUDGET = 25             # iterations of each restart
RESTART_SCALES_RAD = (0.3, 0.6, 1.0)
RESTART_SEED = 0
MAX_STEP_RAD = 0.4             # trust region: the largest joint change of one iteration
# The bent motions (other final postures) are made from the own track's trajectory after this many updates
# (0: the decoded motion), if the final posture collides: with BEND_AHEAD, as seen in the iteration that made
# it, and they join the next (the own track iterates alone this many times); without, as seen in the
# iteration that evaluates it, joining the one after. Measured (bench.avoidance_variants, 4 rounds, seeds
# 0-3, bench/results/avoidance_bend_ahead_seed*.json), 1 with BEND_AHEAD and the hold below against the
# code before (2, neither: the own track alone for 3 iterations): p50 -14, -17, -6, -14 %, per scene
# 0.99-1.01x, mean +20, -0.5, -1, -11 %, the same refusals, sampled plans +3, -3, 0, -1, and 3, 1, 1, 4
# fewer plans that are the decoded motion itself. 1 without either had been measured before (p50 -4.5 to
# -15 %, 1-4 fewer decoded plans) and not adopted for tests/test_sim_obstacles.py, whose plan then grazed
# the simulator's bottle, an object of its cell the request did not name; the test now names the cell's
# objects.
GOAL_POSTURE_AFTER = 1
# BEND_AHEAD alone (GOAL_POSTURE_AFTER = 2, no hold; seed 0): the same bent motions one iteration sooner,
# p50 -1.6 %, per scene 0.99x, but 10 of 27 decoded plans became bent ones.
BEND_AHEAD = True
# When another track of an item comes out clear while the item's own track is closing in (its smallest
# excess rose in its last iteration, and would be >= 0 after the next at HOLD_RATE_FACTOR times that rate,
# or is within HOLD_WITHIN_M m of it), the own track gets HOLD_ITERATIONS more iterations (0: no hold): its
# plan if it comes clear in them, else the other one (the same plan as without the hold, later). Measured
# in the same runs, plans that are the decoded motion itself (the code before: 27, 15, 19, 26): 24, 14, 18,
# 22 as set; 17, 10, 11, 16 without the hold (per scene 0.98-0.99x of as set); 24, 14, 17, 19 with the rate
# alone (factor 1); 24, 14, 17, 22 with 30 mm alone.
HOLD_ITERATIONS = 1
HOLD_RATE_FACTOR = 2.0
HOLD_WITHIN_M = 0.03
GOAL_POSTURES = 10              # other final postures found
# Of them, the ones tried: the GOAL_POSTURE_TRACKS whose bent trajectory collides least; the first
# GOAL_POSTURE_TRACKS_FIRST of those join at once, the others with the restarts (after RESTART_AFTER
# iterations, if the item is still not clear). With the item's own track that is 2 tracks at first, one per
# thread on 2 cores (an iteration of 2 takes ~1.2x one of 1; of 4, 2 a thread, ~2x). A trade, measured with
# bench.avoidance_variants (whole plans, alternated, 4 rounds; bench/results/avoidance_tracks_seed*.json)
# on bench_obstacles' scenes of seeds 0-3 against 3 at once: per-scene time 0.95, 0.97, 0.97, 0.97x; p50
# -7, +4, -15, 0 %; mean +0.4, +0.4, -0.1, +1 %; the same plans refused and as many from the sampled last
# resort in every seed. The scenes whose best-ranked bent motion does not come clear wait for the other bent
# ones until the restarts join: the p50 of the 7-10-obstacle scenes rose in seeds 0 and 3 (5.2 -> 7.4 ms,
# 5.6 -> 8.3 ms; of the 4-6-obstacle ones in seed 3, 2.3 -> 3.7 ms) and stayed in seeds 1 and 2. Before
# (session 5) 3 at once had beaten all 5 at once.
GOAL_POSTURE_TRACKS = 5
GOAL_POSTURE_TRACKS_FIRST = 1
# The ranking looks at every RANK_STRIDE-th waypoint of the bent trajectories (each sphere swept over the
# longer chords between them: a fatter arm, a heuristic only; what is returned is certified at every
# waypoint). Measured on bench_obstacles' scenes (bench.avoidance_variants, alternated, against every
# waypoint): per-scene time 0.97x (5: 0.95x, 7: 0.94x), the same 95 plans, 24 decoded as before, 12 from
# the sampled last resort instead of 13 (7: 14).
RANK_STRIDE = 3
GOAL_POSTURE_SEEDS = 48         # IK starts around the final posture
GOAL_POSTURE_SCALES_RAD = (0.3, 0.6, 1.0, 1.6)   # their noise, in turn
# IK iterations per seed (converged seeds stop): 43.8 of 48 seeds reach the goal in 15, 44.4 in 30 (60 of
# the benchmark's scenes); the same 95 plans from the same starts, p50 5-6 % lower (bench.avoidance_variants)
GOAL_POSTURE_IK_ITERATIONS = 15
GOAL_POSTURE_IK_TOLERANCE_M = 1e-5               # an IK start that ends farther from the goal is dropped
GOAL_POSTURE_SEPARATION_RAD = 0.3                # postures chosen differ by at least this in some joint
# The last resort of an item whose every track ran out: RRT-Connect (atp/plan/sampling.py) from the start to
# collision-free goal postures (IK from SAMPLED_IK_SEEDS seeds around the final posture and as many
# uniform in the joint range), at most SAMPLED_EXTENSIONS tree extensions, SAMPLED_SHORTCUTS shortcuts;
# 0 extensions turns it off.
SAMPLED_EXTENSIONS = 400
SAMPLED_IK_SEEDS = 32
SAMPLED_SHORTCUTS = 40
SAMPLED_EXTRA_CLEARANCE_M = 0.0
SAMPLED_PLACE_BY_CLEARANCE = False   # the waypoints as the escalation places them, instead of equally spaced
# Escalation, only for an item that would otherwise be refused (every track, the sampled one included,
# ran out): collision-free goal postures by IK from up to ESCALATION_IK_SEEDS seeds uniform over the joint
# range (ESCALATION_IK_CHUNK at a time, stopping once ESCALATION_GOALS_ENOUGH are clear), then
# RRT-Connect to them with at most ESCALATION_EXTENSIONS extensions, iterated like a sampled track for
# ESCALATION_ITERATIONS. Deterministic (budgets in seeds and extensions, not seconds); 0 seeds turns it off.
ESCALATION_IK_SEEDS = 8192
ESCALATION_IK_CHUNK = 1024
ESCALATION_IK_ITERATIONS = 40     # measured: 81 % of uniform seeds reach the goal in 40, 82 % in 150
ESCALATION_GOALS_ENOUGH = 8
ESCALATION_GROW_SEEDS = 64        # IK seeds around each clear goal posture found, for more goal-tree roots
ESCALATION_GROW_SCALE_RAD = 0.1   # their noise (0.3 rad: 5 clear instead of 57 on the hardest scene)
ESCALATION_EXTENSIONS = 3000
ESCALATION_ITERATIONS = 40
ESCALATION_EXTRA_CLEARANCE_M = 0.0
ESCALATION_SHORTCUTS = 40


@dataclass
class AvoidanceResult:
    """positions (T, D); min_clearance_m: the smallest certified distance of the arm model to any
    obstacle over the motion (m); worst: index into the item's obstacles of the closest one."""

    positions: np.ndarray
    success: bool
    iterations: int
    min_clearance_m: float
    worst: int
    goal_error_m: float
    via_errors: list[float] = field(default_factory=list)
    reason: str = ""
    start: str = ""            # what the track that came out clear started from: one of TRACK_KINDS
    escalation: "Escalation | None" = None     # the escalation's findings, if it ran


@dataclass(frozen=True)
class Escalation:
    """What the escalation of one item found: IK solutions with the hand at the goal checked, how many
    of them keep the clearance, and per obstacle of the item how many of the colliding ones it was the
    closest obstacle of (O,); found: whether a sampled path to a clear one was found."""

    solutions: int
    clear: int
    blocking: np.ndarray
    found: bool


# What a track starts from: the item's own trajectory, that trajectory bent onto another final posture
# by the goal ramp, smooth noise around the first track, a sampling-based path (atp/plan/sampling.py).
TRACK_KINDS = ("decoded", "other_final_posture", "restart", "sampled")


_WARM: set[str] = set()


def warm_up(robot: Robot | None = None) -> None:
    """Compile the numba kernels, or load them from numba's on-disk cache, once per process (measured
    here: ~0.25 s from the cache, ~6-10 s to compile after a fresh install), so that no request pays for
    it: each kernel on tiny inputs, and, given a robot with collision geometry, tiny avoidances of one and
    of two trajectories at its home posture against a far obstacle, which compile the iteration kernel
    (serial, and over the threads: atp/kernels/parallel.py) for the argument types a real request passes
    (numba compiles one version per type signature)."""
    if "kernels" not in _WARM:
        chain_kernels.warm_up()
        kernels.warm_up()
        parallel_kernels.warm_up()
        timing_kernels.warm_up()
        _WARM.add("kernels")
    if robot is None or "iterate" in _WARM:
        return
    from atp.plan.obstacles import Obstacle
    from atp.plan.projection import Constraints, ProjectionConfig

    try:
        arm_spheres(robot)
    except ArmGeometryError:
        return
    far = Constraints(obstacles=(Obstacle("sphere", (1e3, 1e3, 1e3), radius=0.1, name="warm-up"),))
    for tracks in (1, 2):
        xi = np.tile(np.asarray(robot.home, dtype=np.float64), (tracks, 4, 1))
        avoid_obstacles(robot, xi, robot.fk(xi[:, -1]), [far] * tracks, [[]] * tracks, ProjectionConfig())
    _WARM.add("iterate")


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


def restart_seeds(xi: np.ndarray, count: int, seed: int = RESTART_SEED) -> np.ndarray:
    """count starting trajectories around xi (T, D): smooth STOMP noise (covariance (M^T M)^+ scaled to
    a largest entry of 1, times RESTART_SCALES_RAD in turn), faded in and out so the start and the goal
    waypoint stay where they are. Deterministic. -> (count, T, D)."""
    t_count, dof = xi.shape
    rng = np.random.default_rng(seed)
    factor = metric(t_count).stomp_factor
    phase = np.linspace(0.0, 1.0, t_count)
    fade = (4 * phase * (1 - phase))[:, None]
    scales = np.array([RESTART_SCALES_RAD[k % len(RESTART_SCALES_RAD)] for k in range(count)])
    noise = factor @ rng.standard_normal((count, t_count, dof))
    return xi[None] + scales[:, None, None] * fade[None] * noise


@lru_cache(maxsize=8)
def _posture_noise(dof: int, seed: int, seeds: int, scales_rad: tuple) -> np.ndarray:
    """The goal postures' IK seed offsets (seeds, dof) rad: standard normal draws of the seed's generator
    times scales_rad in turn (the same every call: made once)."""
    scales = np.repeat(scales_rad, -(-seeds // len(scales_rad)))
    out = scales[:, None] * np.random.default_rng(seed).standard_normal((len(scales), dof))
    out.setflags(write=False)
    return out


def goal_postures(robot: Robot, arm: ArmSpheres, obstacles: BatchObstacles, item: int, clearance: float,
                  q_end: np.ndarray, goal: np.ndarray, target_rot: np.ndarray | None, lower: np.ndarray,
                  upper: np.ndarray, count: int | None = None, seed: int = RESTART_SEED) -> np.ndarray:
    """Other final postures (G, D), G <= count, that put the hand on the goal (3,) (and keep the held
    orientation target_rot (3, 3), if any) with the whole arm keeping the clearance: damped least-squares
    IK (the position rows, or all six) from q_end (D,) plus Gaussian noise of GOAL_POSTURE_SCALES_RAD,
    within [lower, upper]; nearest to q_end first (joint-space L1), at least
    GOAL_POSTURE_SEPARATION_RAD apart. Deterministic."""

    count = GOAL_POSTURES if count is None else count
    dof = len(q_end)
    seeds = q_end + _posture_noise(dof, seed, GOAL_POSTURE_SEEDS, GOAL_POSTURE_SCALES_RAD)
    q = reach_batch(robot, goal, target_rot, seeds, lower, upper, GOAL_POSTURE_IK_ITERATIONS,
                    GOAL_POSTURE_IK_TOLERANCE_M, PSEUDO_INVERSE_DAMPING)
    if len(q) == 0:
        return q
    chain = robot.chain
    members, g_start, g_frame, g_local, g_radius = arm.groups
    chosen = kernels.pick_postures(
        q, np.abs(q - q_end).sum(axis=1), int(count), float(GOAL_POSTURE_SEPARATION_RAD), chain._base,
        chain._sin_part, chain._cos_part, chain.axes, arm.joint, arm.centers, arm.radii, members, g_start, g_frame,
        g_local, g_radius, obstacles.packed.table, obstacles.packed.bound, int(item) * obstacles.per_item,
        obstacles.per_item, float(clearance), ARC_FACTOR / 2)
    return q[chosen].reshape(-1, dof)


def sampled_start(robot: Robot, arm: ArmSpheres, obstacles: list, clearance: float, xi: np.ndarray, goal: np.ndarray,
                  target_rot: np.ndarray | None, lower: np.ndarray, upper: np.ndarray,
                  seed: int = RESTART_SEED) -> np.ndarray | None:
    """A trajectory (T, D) from xi's start (xi (T, D)) to a collision-free goal posture along a certified
    RRT-Connect path (shortened, resampled to T waypoints equally spaced in joint space), or None when
    none is found within SAMPLED_EXTENSIONS. Deterministic."""
    from atp.plan.sampling import SceneCheck, goal_configurations, place_by_clearance, resample, rrt_connect, shortcut

    t_count, dof = xi.shape
    rng = np.random.default_rng(seed)
    check = SceneCheck(robot, arm, obstacles, clearance + SAMPLED_EXTRA_CLEARANCE_M, lower, upper)
    scales = np.repeat(GOAL_POSTURE_SCALES_RAD, -(-SAMPLED_IK_SEEDS // len(GOAL_POSTURE_SCALES_RAD)))
    seeds = np.concatenate([xi[-1] + scales[:, None] * rng.standard_normal((len(scales), dof)),
                            rng.uniform(lower, upper, size=(SAMPLED_IK_SEEDS, dof))])
    _, goals = goal_configurations(robot, check, goal, target_rot, seeds)
    if len(goals) == 0:
        return None
    goals = goals[np.argsort(np.abs(goals - xi[-1]).sum(axis=1), kind="stable")]
    path = rrt_connect(check, xi[0], goals, rng, max_extensions=SAMPLED_EXTENSIONS)
    if path is None:
        return None
    path = shortcut(check, path, rng, SAMPLED_SHORTCUTS)
    return place_by_clearance(check, path, t_count) if SAMPLED_PLACE_BY_CLEARANCE else resample(path, t_count)


def escalated_start(robot: Robot, arm: ArmSpheres, obstacles: list, clearance: float, xi: np.ndarray,
                    goal: np.ndarray, target_rot: np.ndarray | None, lower: np.ndarray, upper: np.ndarray,
                    seed: int = RESTART_SEED) -> tuple[np.ndarray | None, Escalation]:
    """sampled_start with the escalation's budget: goal postures from up to ESCALATION_IK_SEEDS uniform IK
    seeds (atp.plan.sampling.clear_goal_postures), RRT-Connect with ESCALATION_EXTENSIONS. -> (a trajectory
    (T, D) or None, what was found). Deterministic."""
    from atp.plan.sampling import (SceneCheck, clear_goal_postures, place_by_clearance, rrt_connect,
                               shortcut)

    t_count, dof = xi.shape
    rng = np.random.default_rng(seed)
    check = SceneCheck(robot, arm, obstacles, clearance + ESCALATION_EXTRA_CLEARANCE_M, lower, upper)
    goals, solutions, blocking = clear_goal_postures(robot, check, goal, target_rot, rng, ESCALATION_IK_SEEDS,
                                                     ESCALATION_IK_CHUNK, ESCALATION_GOALS_ENOUGH,
                                                     ESCALATION_IK_ITERATIONS)
    path = None
    if len(goals):
        # the clear region at the goal can be small (one benchmark scene: 6 clear among ~16000 solutions, all
        # near a joint limit): more roots for the goal tree from IK around the ones found
        seeds = goals[:, None, :] + ESCALATION_GROW_SCALE_RAD * rng.standard_normal((len(goals), ESCALATION_GROW_SEEDS, dof))
        near = reach_batch(robot, goal, target_rot, seeds.reshape(-1, dof), check.lower, check.upper,
                            ESCALATION_IK_ITERATIONS)
        goals = np.concatenate([goals, near[check.configs_free(near)]])
        goals = goals[np.argsort(np.abs(goals - xi[-1]).sum(axis=1), kind="stable")]
        path = rrt_connect(check, xi[0], goals, rng, max_extensions=ESCALATION_EXTENSIONS)
    info = Escalation(solutions, len(goals), blocking, path is not None)
    if path is None:
        return None, info
    return place_by_clearance(check, shortcut(check, path, rng, ESCALATION_SHORTCUTS), t_count), info


@lru_cache(maxsize=8)
def _row_basis(num_waypoints: int, subsamples: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The time weights a row can have, as rows of one matrix E (T + N + 1, T): a waypoint's (one-hot,
    rows 0..T-1), a configuration's (W, rows T..T+N-1), none (the last: padding). -> (E, E K^-1 E^T,
    K^-1 E^T, and K^-1 W^T (T, N) for the cost step)."""
    w = interpolation(num_waypoints, subsamples)
    kinv = metric(num_waypoints).m_pinv
    e = np.concatenate([np.eye(num_waypoints), w, np.zeros((1, num_waypoints))])
    out = (e, e @ kinv @ e.T, kinv @ e.T, kinv @ w.T)
    for a in out:
        a.setflags(write=False)
    return out


@lru_cache(maxsize=8)
def _unit_ramp(num_waypoints: int) -> np.ndarray:
    """The goal ramp M^+ e_T scaled to 1 at the last waypoint (T,): the bend that moves only the end."""
    ramp = metric(num_waypoints).goal_ramp()
    out = ramp / ramp[-1]
    out.setflags(write=False)
    return out


@dataclass
class _Tracks:
    """The trajectories being made collision-free, together: xi (B, T, D), the item each is for (B,), its
    iterations so far and budget (B,), and its kind (B,) (index into TRACK_KINDS; 0: an item's first)."""

    xi: np.ndarray
    item: np.ndarray
    iterations: np.ndarray
    budget: np.ndarray
    kind: np.ndarray

    FIELDS = ("xi", "item", "iterations", "budget", "kind")

    def take(self, keep: np.ndarray) -> "_Tracks":
        return _Tracks(*(getattr(self, f)[keep] for f in _Tracks.FIELDS))

    @staticmethod
    def join(parts: list["_Tracks"]) -> "_Tracks":
        return _Tracks(*(np.concatenate([getattr(p, f) for p in parts]) for f in _Tracks.FIELDS))

    @staticmethod
    def new(xi: np.ndarray, item: int, budget: int, kind) -> "_Tracks":
        k = len(xi)
        return _Tracks(np.array(xi, dtype=np.float64), np.full(k, item), np.zeros(k, dtype=int),
                       np.full(k, budget), np.broadcast_to(kind, (k,)).astype(int))


def avoid(robot: Robot, arm: ArmSpheres, xi: np.ndarray, goal: np.ndarray, constraints: list, obstacles: list,
          clearance: np.ndarray, vias: list, goal_tolerance_m: float, joint_limit_margin_rad: float,
          max_iterations: int = MAX_ITERATIONS, restarts: int = RESTARTS, batch: BatchObstacles | None = None,
          batch_items: np.ndarray | None = None) -> list[AvoidanceResult]:
    """Make each trajectory of xi (B, T, D) (already projected onto its constraints) collision-free
    against its obstacles (a list of Obstacle per item), keeping goal (B, 3), constraints (projection.
    Constraints per item) and vias (per item: (t, kind, target, tol)) met. Never raises for an item.

    Every item starts from its own trajectory (its first track). If that is not clear after
    GOAL_POSTURE_AFTER iterations alone and its final posture collides, tracks towards other final
    postures join (goal_postures; the trajectory after GOAL_POSTURE_AFTER updates bent onto each by the
    goal ramp, the minimum-M-norm change that moves the last waypoint there; GOAL_POSTURE_TRACKS_FIRST of
    them at once); after RESTART_AFTER iterations, `restarts` tracks of smooth noise around the first track
    join too, with the other bent ones. When every track of an item has run out, a sampled track
    (sampled_start) joins; when that is missing or has run out too, the escalation (escalated_start) gives
    one more, once. Every track of every item is iterated together in one batch; an item's result is its
    first track to come out clear (the first track before the others of the same iteration), except that
    a clear track other than the first waits HOLD_ITERATIONS while the first is closing in (_closing_in).
    batch, batch_items (B,): the obstacles already packed (BatchObstacles.of) and each item's index in it,
    instead of packing `obstacles`."""
    b, t_count, dof = xi.shape
    xi = np.array(xi, dtype=np.float64)
    if batch is None:
        batch, batch_items = BatchObstacles.of(obstacles), np.arange(b)
    ebasis, egram, ekw, kwt = _row_basis(t_count, SUBSAMPLES)
    ramp = _unit_ramp(t_count)
    lo, hi = robot.lower + joint_limit_margin_rad, robot.upper - joint_limit_margin_rad
    targets = [robot.fk_pose(xi[i, -1])[:3, :3] if constraints[i].hold_orientation else None for i in range(b)]
    general = np.array([bool(vias[i]) or targets[i] is not None for i in range(b)])
    limited = np.array([bool(constraints[i].joint_limits) for i in range(b)])
    results: list[AvoidanceResult | None] = [None] * b
    best: list[tuple[float, np.ndarray, int, float] | None] = [None] * b
    # 0: first track alone, 1: goal postures joined, 2: restarts joined, 3: sampled, 4: escalated
    stage = np.zeros(b, dtype=int)
    escalations: list[Escalation | None] = [None] * b
    pending: dict[int, np.ndarray] = {}     # item -> the bent tracks that join with the restarts (P, T, D)
    total = np.zeros(b, dtype=int)
    first_budget = max_iterations if restarts == 0 else min(max_iterations, GOAL_POSTURE_AFTER)
    tr = _Tracks(xi.copy(), np.arange(b), np.zeros(b, dtype=int), np.full(b, first_budget), np.zeros(b, dtype=int))
    chain = robot.chain
    members, g_start, g_frame, g_local, g_radius = arm.groups
    per = batch.per_item
    w_cfg = interpolation(t_count, SUBSAMPLES)

    def bend(i: int, xi_i: np.ndarray) -> list[_Tracks]:
        """Item i's trajectory xi_i (T, D) bent onto other final postures (goal_postures): the
        GOAL_POSTURE_TRACKS_FIRST that collide least as new tracks, the next ones pending for the restarts."""
        ends = goal_postures(robot, arm, batch, batch_items[i], clearance[i], xi_i[-1], goal[i], targets[i], lo, hi,
                             seed=RESTART_SEED)
        bent = xi_i[None] + ramp[None, :, None] * (ends - xi_i[-1])[:, None, :]
        order = np.arange(len(bent))
        if len(bent) > GOAL_POSTURE_TRACKS:
            # the bent trajectories that collide least, by one coarse evaluation without Jacobians
            min_e_bent, _, _ = excess(robot, arm, batch, np.full(len(bent), batch_items[i]),
                                      np.full(len(bent), clearance[i]), bent[:, ::RANK_STRIDE])
            order = np.argsort(-min_e_bent, kind="stable")[:GOAL_POSTURE_TRACKS]
        first, late = np.sort(order[:GOAL_POSTURE_TRACKS_FIRST]), np.sort(order[GOAL_POSTURE_TRACKS_FIRST:])
        if len(late):
            pending[i] = bent[late]
        return [_Tracks.new(bent[first], i, RESTART_BUDGET, 1)] if len(first) else []

    held: dict[int, tuple[AvoidanceResult, int]] = {}   # item -> a clear result of another track, its iteration
    own: dict[int, float] = {}          # item -> its own track's smallest excess in this evaluation
    changed = True
    step = 0                            # the iterations so far (every item's own track has as many)
    while len(tr.item):
        nb = len(tr.item)
        if changed:
            # what each track's item asks, gathered once per change of the set of tracks
            items_now = np.unique(tr.item)
            item_of, kind_of = tr.item.tolist(), tr.kind.tolist()
            row0, clear_m, goal_now = batch_items[tr.item] * per, clearance[tr.item], goal[tr.item]
            plain = ~general[tr.item]
            pushed, judge = tr.kind != 3, limited[tr.item]
            limit_rows = judge & plain
            slow = np.flatnonzero(~plain)
            any_judged, unjudged = bool(judge.any()), ~judge
            row_t = np.zeros((nb, 3), dtype=np.int64)
            row_w = np.zeros((nb, 3, dof))
            row_r = np.zeros((nb, 3))
            row_count = np.zeros(nb, dtype=np.int64)
        # --- the rows of the general tracks (via points, held orientation: projection.constraint_rows); the
        # others get goal and joint-limit rows in the kernel
        rows_of: dict[int, Rows] = {}
        if len(slow):
            for j in slow:
                i = tr.item[j]
                rows_of[j] = constraint_rows(robot, tr.xi[j], goal[i], constraints[i], targets[i], vias[i],
                                             goal_tolerance_m, joint_limit_margin_rad, np.eye(dof))
            r_max = max([3] + [len(r.t) for r in rows_of.values()])
            row_t = np.zeros((nb, r_max), dtype=np.int64)
            row_w = np.zeros((nb, r_max, dof))
            row_r = np.zeros((nb, r_max))
            row_count = np.zeros(nb, dtype=np.int64)
            for j, r in rows_of.items():
                k = len(r.t)
                row_t[j, :k], row_w[j, :k], row_r[j, :k], row_count[j] = r.t, r.w, r.resid, k
        # --- the evaluation of every track and its next value, in one kernel; a sampled track is clear by
        # construction but for the waypoints' swept margins: the cost's push on everything in its buffer
        # (it hugs the obstacles) made it worse, so its rows alone take it out
        nxt, min_e, worst, bound_e, end_hit, goal_err = parallel_kernels.iterate(
            tr.xi, w_cfg, row0, clear_m, goal_now, pushed, limit_rows, plain, row_t, row_w, row_r, row_count,
            chain._base, chain._sin_part, chain._cos_part, chain.axes, chain.tail, arm.joint, arm.centers, arm.radii,
            members, g_start, g_frame, g_local, g_radius, batch.packed.table, batch.packed.bound, per, BUFFER_M,
            ARC_FACTOR / 2, CHOMP_STEP, CHOMP_MAX_STEP_RAD, lo, hi, TARGET_M, PSEUDO_INVERSE_DAMPING,
            COLLISION_DAMPING, ebasis, egram, ekw, kwt, ramp, MAX_STEP_RAD)
        ok = goal_err < goal_tolerance_m
        if any_judged:
            # within the joint limits as projection.constraint_rows judges it
            ok &= kernels.within_limits(tr.xi, robot.lower, robot.upper) | unjudged
        via_err: dict[int, list[float]] = {}
        for j, r in rows_of.items():
            via_err[j], ok[j], goal_err[j] = r.via_errors, r.ok, r.goal_error_m
        # --- results and bookkeeping (tracks are in order: an item's first track before its others), on
        # Python lists: a handful of tracks (an item's tracks leave the batch once it has its result)
        total[items_now] += 1
        ok_of, min_of = ok.tolist(), min_e.tolist()
        own_prev, own = own, {}
        for j in range(nb):
            i = item_of[j]
            if kind_of[j] == 0:
                own[i] = min_of[j]
            if not ok_of[j]:
                continue
            if best[i] is None or min_of[j] > best[i][0]:
                best[i] = (min_of[j], tr.xi[j].copy(), int(worst[j]), float(goal_err[j]))
            if min_of[j] >= 0 and results[i] is None and (i not in held or kind_of[j] == 0):
                res = AvoidanceResult(tr.xi[j].copy(), True, int(total[i]) - 1,
                                      _clearance_value(min_of[j], float(bound_e[j]), clearance[i]),
                                      int(worst[j]), float(goal_err[j]), via_err.get(j, []),
                                      start=TRACK_KINDS[kind_of[j]], escalation=escalations[i])
                if HOLD_ITERATIONS and kind_of[j] != 0 and _closing_in(own.get(i, -np.inf), own_prev.get(i, -np.inf)):
                    held[i] = (res, int(total[i]))   # the item's own track, closing in, gets HOLD_ITERATIONS more
                else:
                    results[i] = res
        for i in [i for i, (_, at) in held.items() if total[i] - at >= HOLD_ITERATIONS]:
            res, _ = held.pop(i)
            if results[i] is None:
                results[i] = res
        alive = [results[i] is None for i in item_of]
        joining: list[_Tracks] = []
        if step == first_budget - 1 and restarts > 0 and BEND_AHEAD:
            # the items whose own track's final posture collides in its last lone iteration: their bent
            # motions are made from its next trajectory (this iteration's update) and join the next iteration
            # beside it (if that one is clear, it is the result: an item's own track comes first)
            for j in np.flatnonzero((tr.kind == 0) & end_hit).tolist():
                i = item_of[j]
                if alive[j] and stage[i] == 0:
                    stage[i] = 1
                    tr.budget[j] = min(max_iterations, RESTART_AFTER)
                    joining += bend(i, nxt[j])
        for j in np.flatnonzero(tr.iterations >= tr.budget).tolist():
            if not alive[j]:
                continue
            i = item_of[j]
            if tr.kind[j] != 0 or restarts == 0 or stage[i] == 2:
                alive[j] = False
                continue
            if stage[i] == 0:
                stage[i] = 1
                tr.budget[j] = min(max_iterations, RESTART_AFTER)
                if end_hit[j]:
                    joining += bend(i, tr.xi[j])
            if tr.iterations[j] >= tr.budget[j]:
                stage[i] = 2
                tr.budget[j] = max_iterations
                joining.append(_Tracks.new(restart_seeds(tr.xi[j], restarts, seed=RESTART_SEED), i,
                                           RESTART_BUDGET, 2))
                if i in pending:
                    joining.append(_Tracks.new(pending.pop(i), i, RESTART_BUDGET, 1))
        all_alive = all(alive)
        if restarts > 0 and SAMPLED_EXTENSIONS > 0 and not all_alive:
            # an item whose every track ran out: one more from a sampling-based path, if one is found
            going = {i for a, i in zip(alive, item_of) if a} | {int(p.item[0]) for p in joining}
            for i in sorted(set(item_of) - going):
                if i in held:
                    results[i] = held.pop(i)[0]     # no track of the item goes on: the clear one held stands
                if results[i] is not None:
                    continue
                path = None
                if stage[i] == 2:
                    stage[i] = 3
                    path = sampled_start(robot, arm, obstacles[i], clearance[i], xi[i], goal[i], targets[i], lo, hi)
                    if path is not None:
                        joining.append(_Tracks.new(path[None], i, RESTART_BUDGET, 3))
                if path is None and stage[i] == 3 and ESCALATION_IK_SEEDS > 0:
                    # the plan would be refused: the escalation, once
                    stage[i] = 4
                    path, escalations[i] = escalated_start(robot, arm, obstacles[i], clearance[i], xi[i], goal[i],
                                                           targets[i], lo, hi)
                    if path is not None:
                        joining.append(_Tracks.new(path[None], i, ESCALATION_ITERATIONS, 3))
        if not joining and not any(alive):
            break                           # every item has its result or has run out
        tr.xi = nxt
        tr.iterations += 1
        step += 1
        changed = bool(joining) or not all_alive
        if changed:
            parts = ([tr] if all_alive else [tr.take(np.array(alive, dtype=bool))]) + joining
            tr = _Tracks.join(parts) if len(parts) > 1 else parts[0]
            if joining and b > 1:
                tr = tr.take(np.argsort(tr.item, kind="stable"))     # (one item's tracks are in order already)
    for i, (res, _) in held.items():
        if results[i] is None:
            results[i] = res
    for i in range(b):
        if results[i] is None:
            bm, bx, bw, ge = best[i] if best[i] is not None else (-np.inf, xi[i].copy(), -1, np.nan)
            results[i] = AvoidanceResult(bx, False, int(total[i]), _clearance_value(bm, np.inf, clearance[i]), bw,
                                         ge, [], reason="no collision-free motion found", escalation=escalations[i])
    return results  # type: ignore[return-value]


def _closing_in(now: float, before: float) -> bool:
    """Whether a track whose smallest excess went from before to now (m) is closing in: it rose, and would
    be >= 0 after one more iteration at HOLD_RATE_FACTOR times that rise, or is within HOLD_WITHIN_M of 0."""
    return now > before and now + max(HOLD_RATE_FACTOR * (now - before), HOLD_WITHIN_M) >= 0


def _clearance_value(min_e: float, bound_e: float, clearance: float) -> float:
    """The certified smallest distance (m): from the smallest excess clearance of the near pairs, or
    from the bounding-sphere bound when nothing came near."""
    return float((min_e if np.isfinite(min_e) else bound_e) + clearance)



@dataclass
class ObstacleOutcome:
    """One item of avoid_obstacles: the trajectory (T, D), its certified smallest distance to the
    obstacles (m), the iterations taken, and the error if it is refused."""

    positions: np.ndarray
    min_clearance_m: float | None
    iterations: int
    error: Exception | None
    goal_error_m: float = float("nan")
    via_errors: list[float] = field(default_factory=list)
    start: str | None = None       # what the clear trajectory started from: one of TRACK_KINDS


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
    distance to any obstacle over the motion (B,) m, the closest obstacle (B,), -1 if none near)."""
    batch = BatchObstacles.of(obstacles)
    c = evaluate(robot, arm, batch, np.arange(len(obstacles)), clearance, xi, buffer_m=buffer_m)
    return np.where(np.isfinite(c.min_e), c.min_e + clearance, c.bound_e + clearance), c.worst


def avoid_obstacles(robot: Robot, xi: np.ndarray, goal: np.ndarray, constraints: list, vias: list,
                    cfg) -> list[ObstacleOutcome]:
    """The obstacle stage of projection.project for trajectories xi (B, T, D) that meet their other
    constraints: refuses goals inside an obstacle (UnreachableGoalError) and starts in collision
    (InfeasibleConstraintsError naming the obstacle), makes the rest collision-free or refuses them
    with the penetration left and the obstacle's field."""
    b = xi.shape[0]
    out: list[ObstacleOutcome | None] = [None] * b
    try:
        arm = arm_spheres(robot)
    except ArmGeometryError as e:
        return [ObstacleOutcome(xi[i], None, 0, e) for i in range(b)]
    clearance = np.array([c.clearance_m for c in constraints], dtype=np.float64)
    batch = BatchObstacles.of([list(c.obstacles) for c in constraints])
    per = batch.per_item
    # every item's goal against each of its obstacles (padding rows are far), and its start configuration
    goal_sd, _ = kernels.signed_distances(batch.packed.table, np.repeat(goal, per, axis=0),
                                          np.arange(b * per, dtype=np.int64))
    start_e, start_worst, start_bound = excess(robot, arm, batch, np.arange(b), clearance, xi[:, :1],
                                               buffer_m=BUFFER_M)
    todo = []
    for i, cons in enumerate(constraints):
        obs = cons.obstacles
        inside = np.flatnonzero(goal_sd[i * per:i * per + len(obs)] < clearance[i])
        if len(inside):
            out[i] = ObstacleOutcome(xi[i], None, 0, UnreachableGoalError(
                f"the goal {np.round(goal[i], 4).tolist()} is within {clearance[i]:.3f} m of obstacle "
                f"{obs[int(inside[0])].label}: the hand cannot reach it", best_distance_m=None, field="goal"))
            continue
        start_clear = _clearance_value(float(start_e[i]), float(start_bound[i]), clearance[i])
        if start_clear < clearance[i]:
            o = obs[int(start_worst[i])]
            out[i] = ObstacleOutcome(xi[i], start_clear, 0, InfeasibleConstraintsError(
                f"the start configuration is {start_clear:.3f} m from obstacle {o.label} (clearance "
                f"{clearance[i]:.3f} m): no motion from there is collision-free",
                best_distance_m=float(clearance[i] - start_clear), field=o.field))
            continue
        todo.append(i)
    if todo:
        res = avoid(robot, arm, xi[todo], goal[todo], [constraints[i] for i in todo],
                    [list(constraints[i].obstacles) for i in todo], clearance[todo], [vias[i] for i in todo],
                    cfg.goal_tolerance_m, cfg.joint_limit_margin_rad, batch=batch, batch_items=np.array(todo))
        for i, r in zip(todo, res):
            obs = constraints[i].obstacles
            err = None
            if not r.success:
                err = _refusal(r, list(obs), float(clearance[i]))
            out[i] = ObstacleOutcome(r.positions, r.min_clearance_m, r.iterations, err, r.goal_error_m, r.via_errors,
                                     r.start if r.success else None)
    return out  # type: ignore[return-value]


def _refusal(r: AvoidanceResult, obs: list, clearance: float) -> InfeasibleConstraintsError:
    """The typed refusal of an item avoid could not make clear: the penetration left and the closest
    obstacle; when the escalation found no clear posture at the goal at all, that, and the obstacles
    that block the most postures (field: the first of them)."""
    o = obs[r.worst] if r.worst >= 0 else None
    pen = max(0.0, clearance - r.min_clearance_m)
    esc = r.escalation
    if esc is not None and esc.solutions > 0 and esc.clear == 0:
        order = [int(k) for k in np.argsort(-esc.blocking, kind="stable") if esc.blocking[k] > 0][:3]
        top = obs[order[0]] if order else o
        named = "; ".join([f"obstacle {obs[order[0]].label} blocks {int(esc.blocking[order[0]])} of them (the closest "
                           f"obstacle of each)"] + [f"{obs[k].label} {int(esc.blocking[k])}" for k in order[1:]]
                          if order else [])
        return InfeasibleConstraintsError(
            f"no collision-free posture of the arm with the hand at the goal among {esc.solutions} IK solutions "
            f"(seeds uniform over the joint range): every one is within the clearance ({clearance:.3f} m) of an "
            f"obstacle; {named}. The obstacles appear to block the goal itself (the best motion found stays "
            f"{pen * 1000:.1f} mm inside the clearance)", best_distance_m=pen,
            field=top.field if top else "constraints.obstacles")
    found = ""
    if esc is not None and esc.solutions == 0:
        found = f"; none of {ESCALATION_IK_SEEDS} IK seeds uniform over the joint range reached the goal"
    elif esc is not None:
        found = (f"; {esc.clear} collision-free postures at the goal among {esc.solutions} IK solutions, no "
                 f"path to them within {ESCALATION_EXTENSIONS} extensions" if not esc.found else
                 "; a sampled path to a clear goal posture did not pass the certification")
    return InfeasibleConstraintsError(
        f"no collision-free motion found in {r.iterations} iterations: the arm stays {pen * 1000:.1f} mm inside "
        f"the clearance ({clearance:.3f} m) of obstacle {o.label if o else '?'}{found}", best_distance_m=pen,
        field=o.field if o else "constraints.obstacles")

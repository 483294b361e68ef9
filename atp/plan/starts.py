"""The starting trajectories of the avoidance's tracks besides the item's own (atp/plan/avoidance.py):
its motion bent onto other final postures of the arm at the goal, smooth-noise restarts around it, and
sampling-based paths (atp/plan/sampling.py) for the last resort and the escalation. Each is a pure
function of its inputs and a fixed seed: the same request gives the same starts.

Shapes: xi (T, D) rad; starts (K, T, D) rad; goal (3,) m; orientation: the hand's target at the goal
(atp.robot.orientation.HandOrientation) or None.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from atp.kernels import collision as kernels
from atp.metric import metric
from atp.plan.clearance import ARC_FACTOR, BatchObstacles, excess
from atp.plan.constraints import PSEUDO_INVERSE_DAMPING
from atp.plan.sampling import (SceneCheck, clear_goal_postures, goal_configurations, place_by_clearance, resample,
                               rrt_connect, shortcut)
from atp.robot.ik import reach_batch
from atp.robot.kinematics import Robot
from atp.robot.orientation import HandOrientation
from atp.robot.spheres import ArmSpheres

# --- smooth-noise restarts
RESTART_SCALES_RAD = (0.3, 0.6, 1.0)
RESTART_SEED = 0

# --- other final postures: GOAL_POSTURES found by IK around the final posture, of them the
# GOAL_POSTURE_TRACKS whose bent motion collides least tried (ranked on every RANK_STRIDE-th waypoint,
# each sphere swept over the longer chords between them: a heuristic for choosing only), the first
# GOAL_POSTURE_TRACKS_FIRST at once, the others later (docs/decisions.md: how many at once).
GOAL_POSTURES = 10              # other final postures found
GOAL_POSTURE_TRACKS = 5
GOAL_POSTURE_TRACKS_FIRST = 1
RANK_STRIDE = 3
GOAL_POSTURE_SEEDS = 48         # IK starts around the final posture
GOAL_POSTURE_SCALES_RAD = (0.3, 0.6, 1.0, 1.6)   # their noise, in turn
# IK iterations per seed (converged seeds stop): 43.8 of 48 seeds reach the goal in 15, 44.4 in 30 (60 of
# the benchmark's scenes); the same 95 plans from the same starts, p50 5-6 % lower (bench.avoidance_variants)
GOAL_POSTURE_IK_ITERATIONS = 15
GOAL_POSTURE_IK_TOLERANCE_M = 1e-5               # an IK start that ends farther from the goal is dropped
GOAL_POSTURE_SEPARATION_RAD = 0.3                # postures chosen differ by at least this in some joint
# --- the last resort of an item whose every track ran out: RRT-Connect from the start to collision-free
# goal postures (IK from SAMPLED_IK_SEEDS seeds around the final posture and as many uniform in the joint
# range), at most SAMPLED_EXTENSIONS tree extensions, SAMPLED_SHORTCUTS shortcuts; 0 extensions: off.
SAMPLED_EXTENSIONS = 400
SAMPLED_IK_SEEDS = 32
SAMPLED_SHORTCUTS = 40
SAMPLED_EXTRA_CLEARANCE_M = 0.0
SAMPLED_PLACE_BY_CLEARANCE = False   # the waypoints as the escalation places them, instead of equally spaced

# --- the escalation, only for an item that would otherwise be refused (every track, the sampled one
# included, ran out): collision-free goal postures by IK from up to ESCALATION_IK_SEEDS seeds uniform over
# the joint range (ESCALATION_IK_CHUNK at a time, stopping once ESCALATION_GOALS_ENOUGH are clear), then
# RRT-Connect to them with at most ESCALATION_EXTENSIONS extensions. Deterministic (budgets in seeds and
# extensions, not seconds); 0 seeds turns it off.
ESCALATION_IK_SEEDS = 8192
ESCALATION_IK_CHUNK = 1024
ESCALATION_IK_ITERATIONS = 40     # measured: 81 % of uniform seeds reach the goal in 40, 82 % in 150
ESCALATION_GOALS_ENOUGH = 8
ESCALATION_GROW_SEEDS = 64        # IK seeds around each clear goal posture found, for more goal-tree roots
ESCALATION_GROW_SCALE_RAD = 0.1   # their noise (0.3 rad: 5 clear instead of 57 on the hardest scene)
ESCALATION_EXTENSIONS = 3000
ESCALATION_EXTRA_CLEARANCE_M = 0.0
ESCALATION_SHORTCUTS = 40


@dataclass(frozen=True)
class Escalation:
    """What the escalation of one item found: IK solutions with the hand at the goal checked, how many
    of them keep the clearance, and per obstacle of the item how many of the colliding ones it was the
    closest obstacle of (O,); found: whether a sampled path to a clear one was found."""

    solutions: int
    clear: int
    blocking: np.ndarray
    found: bool


@lru_cache(maxsize=8)
def unit_ramp(num_waypoints: int) -> np.ndarray:
    """The goal ramp M^+ e_T scaled to 1 at the last waypoint (T,): the bend that moves only the end."""
    ramp = metric(num_waypoints).goal_ramp()
    out = ramp / ramp[-1]
    out.setflags(write=False)
    return out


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
                  q_end: np.ndarray, goal: np.ndarray, orientation: HandOrientation | None, lower: np.ndarray,
                  upper: np.ndarray, count: int | None = None, seed: int = RESTART_SEED) -> np.ndarray:
    """Other final postures (G, D), G <= count, that put the hand on the goal (3,) (and keep the held
    hand orientation's target, if any) with the whole arm keeping the clearance: damped least-squares
    IK (the position rows, or all six) from q_end (D,) plus Gaussian noise of GOAL_POSTURE_SCALES_RAD,
    within [lower, upper]; nearest to q_end first (joint-space L1), at least
    GOAL_POSTURE_SEPARATION_RAD apart. Deterministic."""

    count = GOAL_POSTURES if count is None else count
    dof = len(q_end)
    seeds = q_end + _posture_noise(dof, seed, GOAL_POSTURE_SEEDS, GOAL_POSTURE_SCALES_RAD)
    q = reach_batch(robot, goal, orientation, seeds, lower, upper, GOAL_POSTURE_IK_ITERATIONS,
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
                  orientation: HandOrientation | None, lower: np.ndarray, upper: np.ndarray,
                  seed: int = RESTART_SEED) -> np.ndarray | None:
    """A trajectory (T, D) from xi's start (xi (T, D)) to a collision-free goal posture along a certified
    RRT-Connect path (shortened, resampled to T waypoints equally spaced in joint space), or None when
    none is found within SAMPLED_EXTENSIONS. Deterministic."""
    t_count, dof = xi.shape
    rng = np.random.default_rng(seed)
    check = SceneCheck(robot, arm, obstacles, clearance + SAMPLED_EXTRA_CLEARANCE_M, lower, upper)
    scales = np.repeat(GOAL_POSTURE_SCALES_RAD, -(-SAMPLED_IK_SEEDS // len(GOAL_POSTURE_SCALES_RAD)))
    seeds = np.concatenate([xi[-1] + scales[:, None] * rng.standard_normal((len(scales), dof)),
                            rng.uniform(lower, upper, size=(SAMPLED_IK_SEEDS, dof))])
    _, goals = goal_configurations(robot, check, goal, orientation, seeds)
    if len(goals) == 0:
        return None
    goals = goals[np.argsort(np.abs(goals - xi[-1]).sum(axis=1), kind="stable")]
    path = rrt_connect(check, xi[0], goals, rng, max_extensions=SAMPLED_EXTENSIONS)
    if path is None:
        return None
    path = shortcut(check, path, rng, SAMPLED_SHORTCUTS)
    return place_by_clearance(check, path, t_count) if SAMPLED_PLACE_BY_CLEARANCE else resample(path, t_count)


def escalated_start(robot: Robot, arm: ArmSpheres, obstacles: list, clearance: float, xi: np.ndarray,
                    goal: np.ndarray, orientation: HandOrientation | None, lower: np.ndarray, upper: np.ndarray,
                    seed: int = RESTART_SEED) -> tuple[np.ndarray | None, Escalation]:
    """sampled_start with the escalation's budget: goal postures from up to ESCALATION_IK_SEEDS uniform IK
    seeds (atp.plan.sampling.clear_goal_postures), RRT-Connect with ESCALATION_EXTENSIONS. -> (a trajectory
    (T, D) or None, what was found). Deterministic."""
    t_count, dof = xi.shape
    rng = np.random.default_rng(seed)
    check = SceneCheck(robot, arm, obstacles, clearance + ESCALATION_EXTRA_CLEARANCE_M, lower, upper)
    goals, solutions, blocking = clear_goal_postures(robot, check, goal, orientation, rng, ESCALATION_IK_SEEDS,
                                                     ESCALATION_IK_CHUNK, ESCALATION_GOALS_ENOUGH,
                                                     ESCALATION_IK_ITERATIONS)
    path = None
    if len(goals):
        # the clear region at the goal can be small (one benchmark scene: 6 clear among ~16000 solutions, all
        # near a joint limit): more roots for the goal tree from IK around the ones found
        seeds = goals[:, None, :] + ESCALATION_GROW_SCALE_RAD * rng.standard_normal((len(goals), ESCALATION_GROW_SEEDS, dof))
        near = reach_batch(robot, goal, orientation, seeds.reshape(-1, dof), check.lower, check.upper,
                            ESCALATION_IK_ITERATIONS)
        goals = np.concatenate([goals, near[check.configs_free(near)]])
        goals = goals[np.argsort(np.abs(goals - xi[-1]).sum(axis=1), kind="stable")]
        path = rrt_connect(check, xi[0], goals, rng, max_extensions=ESCALATION_EXTENSIONS)
    info = Escalation(solutions, len(goals), blocking, path is not None)
    if path is None:
        return None, info
    return place_by_clearance(check, shortcut(check, path, rng, ESCALATION_SHORTCUTS), t_count), info


def bent_motions(robot: Robot, arm: ArmSpheres, obstacles: BatchObstacles, item: int, clearance: float,
                 xi: np.ndarray, goal: np.ndarray, orientation: HandOrientation | None, lower: np.ndarray,
                 upper: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """xi (T, D) bent onto other final postures (goal_postures) by the goal ramp, the minimum-M-norm change
    that moves only the end, so that the shape of the motion stays -> (the GOAL_POSTURE_TRACKS_FIRST that
    collide least (F, T, D), the next ones, to try later (L, T, D)), each in the order of their postures."""
    ends = goal_postures(robot, arm, obstacles, item, clearance, xi[-1], goal, orientation, lower, upper,
                         seed=RESTART_SEED)
    bent = xi[None] + unit_ramp(len(xi))[None, :, None] * (ends - xi[-1])[:, None, :]
    order = np.arange(len(bent))
    if len(bent) > GOAL_POSTURE_TRACKS:
        # the bent trajectories that collide least, by one coarse evaluation without Jacobians
        min_e_bent, _, _ = excess(robot, arm, obstacles, np.full(len(bent), item), np.full(len(bent), clearance),
                                  bent[:, ::RANK_STRIDE])
        order = np.argsort(-min_e_bent, kind="stable")[:GOAL_POSTURE_TRACKS]
    first, late = np.sort(order[:GOAL_POSTURE_TRACKS_FIRST]), np.sort(order[GOAL_POSTURE_TRACKS_FIRST:])
    return bent[first], bent[late]

"""Trajectory augmentation, exactly the paper's equations (Sec. III-B).

    goal perturbation   dq_T ~ N(0, Sigma_g),   dxi_g = M^+ [0, ..., 0, dq_T]^T           (eq. 7)
    smooth noise        xi_beta ~ sum_m U(m) N(xi_demo_m, a (M^T M)^+)                     (eq. 10)
    sample              xi = dxi_g + xi_beta                                                (eq. 11)

(M^T M)^+ is scaled so its largest entry is 1 (STOMP), so `a` is a variance in rad^2. Both terms are
zero at the first waypoint: the start configuration never moves. Samples that leave the joint limits
are redrawn. Shapes: demos (N, T, D); samples (S, T, D); goals (S, 3).

An option, not in the paper (`goal_perturbation="hand_path"`, measured in bench/generalization):
the paper's dxi_g spreads a goal change as a straight ramp over time and lets the hand's orientation
drift with it; a teacher who shows the grasp at another goal moves the hand's path instead. So:

    dq_T ~ N(0, Sigma_g + a K_TT I) as in eq. 7 (plus the variance the paper's noise adds at the goal,
        so the goals spread as the paper's samples' do), read as the goal shift
        dx = FK(q_T + dq_T) - FK(q_T)      (3,)
    the demonstration's own progress  s_t in [0, 1]: 0 at the start, 1 from its last stop (the
        approach, which belongs to the object) on, before that the hand's progress towards that stop
    each waypoint solved by IK for the hand at  FK(q_t) + s_t dx  with the demo's orientation R_t,
        from q_t (damped least squares: the nearest posture, no null-space pull)
    and the smooth noise pinned at both ends (`noise_fixed_goal`): eps ~ N(0, a K_b),
        K_b = (M^T M)^+ conditioned on eps_T = 0, so the goals are the shifted goals exactly.

A sample whose waypoints the IK cannot reach (the hand's pose out of reach, the arm jumping branch)
is redrawn like one outside the limits, so goals the teacher could not show are not taught either.

Options for a kind taught at several goals (not in the paper; `--motion-types auto` sets them,
kinds_augmentation): `neighbour_fraction` narrows each demonstration's goal spread to a fraction of the
way to its kind's nearest goal, and `kind_blend` blends each sample's demonstration with its kind's
nearest; with `kind_blend_weights="goal"` the sample's goal is drawn first and the blend is weighted by
its demonstrations' goal distances to it and moved onto it (goal_blends):

    g = FK(q_T + dq_T),  w_j ~ 1 / |x_j - g|^2 over the demonstration and its neighbours,
    xi = moved_onto(sum_j w_j xi_j, g) + eps
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from atp.constants import (DEFAULT_GOAL_STD_RAD, DEFAULT_NUM_SAMPLES, DEFAULT_STOMP_VARIANCE_RAD2,
                           GENERIC_GOAL_STD_RAD)
from atp.errors import InvalidArgumentError
from atp.robot.ik import solve_ik_batch
from atp.robot.kinematics import Robot
from atp.metric import metric

MAX_REDRAW_ROUNDS = 50
GOAL_PERTURBATIONS = ("ramp", "hand_path")
KIND_BLEND_WEIGHTS = ("dirichlet", "goal")
BLEND_MIN_GOAL_DISTANCE_M = 1e-3     # "goal" blend weights: a goal nearer a demonstrated one counts as this far
# A waypoint where the hand's speed has a local minimum below this fraction of its peak is a stop (a
# key pose of the teacher: minimum-jerk segments stop there).
STOP_SPEED_FRACTION = 0.1
HAND_PATH_IK_ITERATIONS = 50            # damped Gauss-Newton from the demo's posture; 3-8 typically
HAND_PATH_POSITION_TOL_M = 1e-4         # a waypoint's IK further than this from its target: unreachable
HAND_PATH_ORIENTATION_TOL_RAD = 1e-3
# A perturbed sample whose joints jump more than this between two waypoints changed IK branch (the
# demonstrations' largest step is 0.13 rad); it is redrawn.
HAND_PATH_MAX_STEP_RAD = 0.5


@dataclass(frozen=True)
class AugmentationConfig:
    """num_samples: S; goal_std_rad: sqrt(diag(Sigma_g)), one value or one per joint (rad);
    stomp_variance_rad2: `a` (rad^2); seed: RNG seed; goal_perturbation: "ramp" (the paper's eq. 7)
    or "hand_path" (see the module's doc); noise_fixed_goal: the smooth noise pinned at the last
    waypoint too (None: on with "hand_path", off with "ramp")."""

    num_samples: int = DEFAULT_NUM_SAMPLES
    goal_std_rad: float | tuple[float, ...] = DEFAULT_GOAL_STD_RAD
    stomp_variance_rad2: float = DEFAULT_STOMP_VARIANCE_RAD2
    seed: int = 0
    goal_perturbation: str = "ramp"
    noise_fixed_goal: bool | None = None
    # Not in the paper: with a kind demonstrated at several goals, each demonstration's goal perturbation is
    # scaled down so that its samples' goals spread about `neighbour_fraction` of the way to the nearest
    # demonstrated goal of its kind (never up; a kind shown at one goal keeps Sigma_g): between
    # demonstrations the decoder is taught by both neighbours, not by one warped over the other. None: off.
    neighbour_fraction: float | None = None
    # Not in the paper: each sample's base trajectory is a convex combination (weights: kind_blend_weights) of
    # its demonstration and the `kind_blend` demonstrations of its kind nearest to it by goal, so that the
    # samples fill the space between a kind's demonstrated goals with motions between theirs (a kind shown
    # at fewer goals blends what it has; alone, none). Needs the kinds (--motion-types auto). None: off.
    kind_blend: int | None = None
    # How the blend's weights are drawn (with kind_blend): "dirichlet" (Dirichlet(1), the sample's goal is
    # wherever the blend and its goal perturbation end), or "goal": the sample's goal is drawn first (its
    # demonstration's goal moved by the goal perturbation), the weights are the inverse squared distances of
    # the blended demonstrations' goals to it (BLEND_MIN_GOAL_DISTANCE_M at least), and the blend is moved onto
    # it (moved_onto): at every goal one motion, the teacher's rule between the goals it showed.
    kind_blend_weights: str = "dirichlet"

    def __post_init__(self):
        if self.num_samples < 1:
            raise InvalidArgumentError("num_samples must be at least 1", field="num_samples")
        if np.any(np.asarray(self.goal_std_rad) < 0) or self.stomp_variance_rad2 < 0:
            raise InvalidArgumentError("goal_std_rad and stomp_variance_rad2 must be >= 0", field="augmentation")
        if self.neighbour_fraction is not None and not 0 < self.neighbour_fraction <= 2:
            raise InvalidArgumentError("neighbour_fraction must be in (0, 2]", field="neighbour_fraction")
        if self.kind_blend is not None and not (isinstance(self.kind_blend, int) and self.kind_blend >= 1):
            raise InvalidArgumentError("kind_blend must be a whole number >= 1", field="kind_blend")
        if self.kind_blend_weights not in KIND_BLEND_WEIGHTS:
            raise InvalidArgumentError(f"kind_blend_weights must be one of {KIND_BLEND_WEIGHTS}, got "
                                       f"{self.kind_blend_weights!r}", field="kind_blend_weights")
        if self.kind_blend is not None and self.goal_perturbation == "hand_path":
            raise InvalidArgumentError("kind_blend works with the ramp goal perturbation only", field="kind_blend")
        if self.goal_perturbation not in GOAL_PERTURBATIONS:
            raise InvalidArgumentError(f"goal_perturbation must be one of {GOAL_PERTURBATIONS}, got "
                                       f"{self.goal_perturbation!r}", field="goal_perturbation")

    @property
    def pinned_noise(self) -> bool:
        """Whether the smooth noise is zero at the last waypoint as well as the first."""
        if self.noise_fixed_goal is None:
            return self.goal_perturbation == "hand_path"
        return bool(self.noise_fixed_goal)


def default_goal_std(dof: int) -> tuple[float, ...]:
    """sqrt(diag(Sigma_g)) for an arm of `dof` joints (rad): the values tuned on the paper's 7-joint arm,
    GENERIC_GOAL_STD_RAD on every joint of other arms."""
    return tuple(DEFAULT_GOAL_STD_RAD) if dof == len(DEFAULT_GOAL_STD_RAD) else (GENERIC_GOAL_STD_RAD,) * dof


def goal_perturbations(rng: np.random.Generator, count: int, num_waypoints: int, goal_std: np.ndarray) -> np.ndarray:
    """dxi_g = M^+ [0, ..., 0, dq_T], dq_T ~ N(0, diag(goal_std^2)). -> (count, T, D)."""
    dq = rng.standard_normal((count, goal_std.shape[0])) * goal_std
    return metric(num_waypoints).goal_ramp()[None, :, None] * dq[:, None, :]


def smooth_noise(rng: np.random.Generator, count: int, num_waypoints: int, dof: int, variance: float) -> np.ndarray:
    """eps ~ N(0, a (M^T M)^+) independently per joint. -> (count, T, D)."""
    factor = metric(num_waypoints).stomp_factor
    white = rng.standard_normal((count, num_waypoints, dof))
    return np.sqrt(variance) * np.einsum("ts,bsd->btd", factor, white)


@lru_cache(maxsize=8)
def pinned_noise_factor(num_waypoints: int) -> np.ndarray:
    """F (T, T) with F F^T = K_b: the STOMP covariance (M^T M)^+ (max entry 1) conditioned on the last
    waypoint being 0, K_b = K - K[:, T] K[T, :] / K[T, T]. Zero rows at both ends."""
    k = metric(num_waypoints).stomp_cov
    kb = k - np.outer(k[:, -1], k[-1]) / k[-1, -1]
    kb = 0.5 * (kb + kb.T)
    w, v = np.linalg.eigh(kb)
    factor = v * np.sqrt(np.clip(w, 0.0, None))
    factor[[0, -1]] = 0.0
    factor.setflags(write=False)
    return factor


def pinned_smooth_noise(rng: np.random.Generator, count: int, num_waypoints: int, dof: int,
                        variance: float) -> np.ndarray:
    """eps ~ N(0, a K_b) independently per joint, zero at the first and the last waypoint. -> (count, T, D)."""
    white = rng.standard_normal((count, num_waypoints, dof))
    return np.sqrt(variance) * np.einsum("ts,bsd->btd", pinned_noise_factor(num_waypoints), white)


def progress_profile(hand: np.ndarray) -> np.ndarray:
    """How far along its own motion a demonstration is at each waypoint. hand (N, T, 3) m, the
    end-effector path -> s (N, T) in [0, 1], non-decreasing.

    The last stop (an interior local minimum of the hand's speed below STOP_SPEED_FRACTION of its
    peak) starts the approach: s = 1 from there on (the approach moves with the goal, whole). Before
    it, s is the hand's progress from the start towards that stop, (x_t - x_0).(x_k - x_0) / |x_k - x_0|^2
    (for a straight minimum-jerk segment: its phase). Without a stop, the progress towards the goal."""
    hand = np.asarray(hand, dtype=np.float64)
    n, t, _ = hand.shape
    out = np.ones((n, t))
    speed = np.zeros((n, t))
    speed[:, 1:-1] = 0.5 * np.linalg.norm(hand[:, 2:] - hand[:, :-2], axis=-1)
    for i in range(n):
        v = speed[i]
        stops = [k for k in range(1, t - 1)
                 if v[k] <= v[k - 1] and v[k] <= v[k + 1] and v[k] < STOP_SPEED_FRACTION * v.max()]
        k = stops[-1] if stops else t - 1
        d = hand[i, k] - hand[i, 0]
        denom = float(d @ d)
        if denom == 0.0:
            out[i, :k] = np.linspace(0.0, 1.0, k + 1)[:-1]
        else:
            out[i, :k] = np.clip(np.maximum.accumulate((hand[i, :k] - hand[i, 0]) @ d / denom), 0.0, 1.0)
        out[i, 0] = 0.0
    return out


def goal_shifts(robot: Robot, goal_configs: np.ndarray, dq: np.ndarray) -> np.ndarray:
    """The paper's goal perturbation read in Cartesian space: FK(q_T + dq_T) - FK(q_T).
    goal_configs (S, D), dq (S, D) rad -> (S, 3) m."""
    return robot.fk(goal_configs + dq) - robot.fk(goal_configs)


def hand_path_perturbations(robot: Robot, demos: np.ndarray, which: np.ndarray, shifts: np.ndarray,
                            profiles: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Move each sample's demonstration's hand path by s_t dx, the hand's orientation kept, postures
    by IK from the demonstration's. demos (N, T, D); which (S,) demo index; shifts (S, 3) m;
    profiles (N, T) (default: progress_profile of the demos).

    Returns (dxi (S, T, D) rad, zero at t = 0; ok (S,): every waypoint reached within
    HAND_PATH_POSITION_TOL_M / HAND_PATH_ORIENTATION_TOL_RAD and no step above HAND_PATH_MAX_STEP_RAD)."""
    n, t, d = demos.shape
    poses = robot.fk_pose(demos)                                    # (N, T, 4, 4)
    if profiles is None:
        profiles = progress_profile(poses[..., :3, 3])
    s = len(which)
    target_p = poses[which, 1:, :3, 3] + profiles[which, 1:, None] * shifts[:, None, :]     # (S, T-1, 3)
    target_r = poses[which, 1:, :3, :3]
    seed = demos[which, 1:]
    q, err_p, err_r = solve_ik_batch(robot, target_p.reshape(-1, 3), target_r.reshape(-1, 3, 3),
                                     seed.reshape(-1, d), max_iterations=HAND_PATH_IK_ITERATIONS, nullspace_gain=0.0)
    dxi = np.zeros((s, t, d))
    dxi[:, 1:] = q.reshape(s, t - 1, d) - seed
    reached = ((err_p < HAND_PATH_POSITION_TOL_M) & (err_r < HAND_PATH_ORIENTATION_TOL_RAD)).reshape(s, t - 1)
    steps = np.abs(np.diff(demos[which] + dxi, axis=1)).max(axis=(1, 2))
    return dxi, reached.all(axis=1) & (steps <= HAND_PATH_MAX_STEP_RAD)


AUTO_NEIGHBOUR_FRACTION = 0.5
AUTO_KIND_BLEND = 4
SAME_GOAL_M = 0.01     # demonstrations whose goals are closer than this (m) are at one goal (neighbour_fraction,
                        # kind_blend)


def neighbour_goal_scales(robot: Robot, demos: np.ndarray, kind: np.ndarray, goal_std: np.ndarray,
                          fraction: float) -> np.ndarray:
    """Per demonstration (N,), the factor on its goal perturbation (<= 1) that makes its goals spread
    (the hand's expected shift under dq_T ~ N(0, diag(goal_std^2)), sqrt(trace(J Sigma_g J^T)) at its last
    waypoint) `fraction` of the distance to the nearest demonstrated goal of the same kind (kind (N,),
    kind_neighbours); 1 for a demonstration alone in its kind or at the same goal as the others of it."""
    goals = robot.fk(demos[:, -1])
    scales = np.ones(len(demos))
    for i, nearest in enumerate(kind_neighbours(robot, demos, kind, 1)):
        if not len(nearest):
            continue
        jac = robot.jacobian(demos[i, -1])[:3]
        spread = float(np.sqrt(np.trace(jac @ np.diag(goal_std**2) @ jac.T)))
        if spread > 0:
            scales[i] = min(1.0, fraction * float(np.linalg.norm(goals[nearest[0]] - goals[i])) / spread)
    return scales


def kinds_augmentation(goal_perturbation: str = "ramp") -> dict:
    """The AugmentationConfig fields `--motion-types auto` sets: with the ramp goal perturbation, a kind
    shown at several goals spreads each demonstration's goals AUTO_NEIGHBOUR_FRACTION of the way to its
    nearest and blends AUTO_KIND_BLEND neighbours weighted by the sample's goal ("goal"); a kind shown at one
    goal is augmented as the paper does, bit for bit. None with hand_path (kind_blend is the ramp's only).
    Measured on bench/bench_family.py (docs/results.md, docs/decisions.md)."""
    if goal_perturbation != "ramp":
        return {}
    return {"neighbour_fraction": AUTO_NEIGHBOUR_FRACTION, "kind_blend": AUTO_KIND_BLEND,
            "kind_blend_weights": "goal"}


def kind_neighbours(robot: Robot, demos: np.ndarray, kind: np.ndarray, count: int) -> list[np.ndarray]:
    """Per demonstration i of demos (N, T, D): the indices of up to `count` others of its kind (kind (N,))
    whose goals are at least SAME_GOAL_M from its own, nearest first by the distance between
    their final hand positions (demonstrations at one goal are not blended: the blend teaches how a kind
    bends with the goal, and a kind shown at one goal is augmented as the paper does)."""
    goals = robot.fk(demos[:, -1])
    out = []
    for i in range(len(demos)):
        dist = np.linalg.norm(goals - goals[i], axis=1)
        same = np.flatnonzero((kind == kind[i]) & (dist >= SAME_GOAL_M))
        order = np.argsort(dist[same], kind="stable")
        out.append(same[order[:count]])
    return out


def inverse_square_weights(goals: np.ndarray, goal: np.ndarray,
                           min_distance_m: float = BLEND_MIN_GOAL_DISTANCE_M) -> np.ndarray:
    """Weights (M,) summing to 1 of goals (M, 3) m by the inverse squared distance to goal (3,) m, a goal
    nearer than min_distance_m counting as that far."""
    dist = np.maximum(np.linalg.norm(goals - goal, axis=1), min_distance_m)
    return dist**-2 / np.sum(dist**-2)


def convex_blends(demos: np.ndarray, which: np.ndarray, neighbours: list[np.ndarray], weights) -> np.ndarray:
    """Per sample s (S,) of demonstration i = which[s]: the convex combination of it and its neighbours
    with weights(s, members) (M,) over members = [i, *neighbours[i]], demos (N, T, D) -> (S, T, D); a
    demonstration without neighbours as it is. All demonstrations start at home, so the combinations do
    too (their first waypoint is demonstration i's own)."""
    out = np.empty((len(which), *demos.shape[1:]))
    for s, i in enumerate(which):
        if not len(neighbours[i]):
            out[s] = demos[i]
            continue
        members = np.concatenate([[i], neighbours[i]]).astype(int)
        out[s] = np.tensordot(weights(s, members), demos[members], axes=1)
        out[s, 0] = demos[i, 0]                 # equal up to rounding: kept bit for bit
    return out


def blended_bases(rng: np.random.Generator, demos: np.ndarray, which: np.ndarray,
                  neighbours: list[np.ndarray]) -> np.ndarray:
    """convex_blends with Dirichlet(1) weights: demos (N, T, D) -> (S, T, D)."""
    return convex_blends(demos, which, neighbours, lambda s, members: rng.dirichlet(np.ones(len(members))))


def moved_onto(robot: Robot, demos: np.ndarray, goals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each demonstration (B, T, D) rad moved so that its hand ends at goals (B, 3) m: the last waypoint
    by IK seeded (and held in the null space) at its own, the change dq_T spread as (M^+ e_T) dq_T, the
    start kept. -> (moved (B, T, D) rad, the IK's position error (B,) m)."""
    last = demos[:, -1]
    q_goal, err, _ = solve_ik_batch(robot, goals, None, last)
    ramp = metric(demos.shape[1]).goal_ramp()
    ramp = ramp / ramp[-1]
    return demos + ramp[None, :, None] * (q_goal - last)[:, None, :], err


def goal_blends(robot: Robot, demos: np.ndarray, which: np.ndarray, neighbours: list[np.ndarray],
                goals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per sample (S,) of demonstration which[s] with its goal goals[s] (S, 3) m: the blend of it and its
    neighbours weighted by the inverse squared distance of their goals to the sample's goal (at least
    BLEND_MIN_GOAL_DISTANCE_M), moved onto that goal (moved_onto). demos (N, T, D) ->
    (bases (S, T, D) rad, reached (S,): the IK met HAND_PATH_POSITION_TOL_M). A demonstration without
    neighbours is moved onto its goal alone."""
    demo_goals = robot.fk(demos[:, -1])
    blends = convex_blends(demos, which, neighbours,
                           lambda s, members: inverse_square_weights(demo_goals[members], goals[s]))
    moved, err = moved_onto(robot, blends, goals)
    return moved, err < HAND_PATH_POSITION_TOL_M


def augment(robot: Robot, demos: np.ndarray, config: AugmentationConfig,
            kind: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sample the augmented dataset around demos (N, T, D); kind (N,): the demonstrations' kinds (with
    config.neighbour_fraction: the goal spread per demonstration, neighbour_goal_scales; with
    config.kind_blend: each sample's base blended with its kind's neighbours, blended_bases).

    Returns (samples (S, T, D) rad, goals (S, 3) m = FK of each sample's last waypoint,
    demo_index (S,) which demonstration each sample was drawn around).
    """
    n, t, d = demos.shape
    if d != robot.dof:
        raise InvalidArgumentError(f"demos: expected (N, T, {robot.dof}), got {demos.shape}", field="demos")
    rng = np.random.default_rng(config.seed)
    goal_std = np.asarray(config.goal_std_rad, dtype=np.float64)
    if goal_std.ndim > 1 or goal_std.size not in (1, d):
        raise InvalidArgumentError(f"goal_std_rad: one value or one per joint ({d}) expected, got {goal_std.size}",
                                   field="goal_std_rad")
    goal_std = np.broadcast_to(goal_std.reshape(-1), (d,))
    scale = np.ones(n)
    if config.neighbour_fraction is not None and kind is not None:
        scale = neighbour_goal_scales(robot, demos, np.asarray(kind), goal_std, config.neighbour_fraction)
    out = np.empty((config.num_samples, t, d))
    # The demonstration of each sample is drawn once (U(m)); a sample outside the limits redraws
    # only its noise, so the mixture weights stay uniform.
    which = rng.integers(0, n, size=config.num_samples)
    bases = demos[which]
    neighbours = None
    if config.kind_blend is not None and kind is not None:
        neighbours = kind_neighbours(robot, demos, np.asarray(kind), config.kind_blend)
    by_goal = neighbours is not None and config.kind_blend_weights == "goal"
    if by_goal:
        blended = np.array([len(neighbours[i]) > 0 for i in which], dtype=bool)
    elif neighbours is not None:
        bases = blended_bases(rng, demos, which, neighbours)
    todo = np.arange(config.num_samples)
    noise = pinned_smooth_noise if config.pinned_noise else smooth_noise
    hand_path = config.goal_perturbation == "hand_path"
    profiles = progress_profile(robot.fk(demos)) if hand_path else None
    # With the noise pinned at the goal, dq_T also takes the noise's variance at the last waypoint, so
    # the goals spread as the paper's samples' do (their noise moves the goal too).
    end_var = 0.0 if not config.pinned_noise else config.stomp_variance_rad2 * metric(t).stomp_cov[-1, -1]
    hand_goal_std = np.sqrt(goal_std**2 + end_var)
    for _ in range(MAX_REDRAW_ROUNDS):
        k = len(todo)
        eps = noise(rng, k, t, d, config.stomp_variance_rad2)
        if hand_path:
            dq = rng.standard_normal((k, d)) * hand_goal_std * scale[which[todo], None]
            pert, reached = hand_path_perturbations(robot, demos, which[todo],
                                                    goal_shifts(robot, demos[which[todo], -1], dq), profiles)
        else:
            pert = goal_perturbations(rng, k, t, goal_std) * scale[which[todo], None, None]
            reached = np.ones(k, dtype=bool)
        if by_goal and blended[todo].any():
            # The goal first, then the blend that the demonstrations around it make there, moved onto it.
            b = np.flatnonzero(blended[todo])
            goals_b = robot.fk(demos[which[todo[b]], -1] + pert[b, -1])
            moved, reached[b] = goal_blends(robot, demos, which[todo[b]], neighbours, goals_b)
            pert[b] = moved - bases[todo[b]]
        cand = bases[todo] + eps + pert
        ok = np.all(robot.within_limits(cand), axis=1) & reached
        out[todo[ok]] = cand[ok]
        todo = todo[~ok]
        if len(todo) == 0:
            break
    else:
        raise InvalidArgumentError(
            f"augmentation keeps leaving the joint limits or the reach ({len(todo)} samples left after "
            f"{MAX_REDRAW_ROUNDS} rounds): reduce goal_std_rad or stomp_variance_rad2", field="augmentation")
    goals = robot.fk(out[:, -1])
    return out, goals, which

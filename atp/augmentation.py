"""Trajectory augmentation, exactly the paper's equations (Sec. III-B).

    goal perturbation   dq_T ~ N(0, Sigma_g),   dxi_g = M^+ [0, ..., 0, dq_T]^T           (eq. 7)
    smooth noise        xi_beta ~ sum_m U(m) N(xi_demo_m, a (M^T M)^+)                     (eq. 10)
    sample              xi = dxi_g + xi_beta                                                (eq. 11)

(M^T M)^+ is scaled so its largest entry is 1 (STOMP), so `a` is a variance in rad^2. Both terms are
zero at the first waypoint: the start configuration never moves. Samples that leave the joint limits
are redrawn. Shapes: demos (N, T, D); samples (S, T, D); goals (S, 3).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from atp.constants import (DEFAULT_GOAL_STD_RAD, DEFAULT_NUM_SAMPLES, DEFAULT_STOMP_VARIANCE_RAD2,
                           GENERIC_GOAL_STD_RAD)
from atp.errors import InvalidArgumentError
from atp.kinematics import Robot
from atp.metric import metric

MAX_REDRAW_ROUNDS = 50


@dataclass(frozen=True)
class AugmentationConfig:
    """num_samples: S; goal_std_rad: sqrt(diag(Sigma_g)), one value or one per joint (rad);
    stomp_variance_rad2: `a` (rad^2); seed: RNG seed."""

    num_samples: int = DEFAULT_NUM_SAMPLES
    goal_std_rad: float | tuple[float, ...] = DEFAULT_GOAL_STD_RAD
    stomp_variance_rad2: float = DEFAULT_STOMP_VARIANCE_RAD2
    seed: int = 0

    def __post_init__(self):
        if self.num_samples < 1:
            raise InvalidArgumentError("num_samples must be at least 1", field="num_samples")
        if np.any(np.asarray(self.goal_std_rad) < 0) or self.stomp_variance_rad2 < 0:
            raise InvalidArgumentError("goal_std_rad and stomp_variance_rad2 must be >= 0", field="augmentation")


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


def augment(robot: Robot, demos: np.ndarray, config: AugmentationConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sample the augmented dataset around demos (N, T, D).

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
    out = np.empty((config.num_samples, t, d))
    # The demonstration of each sample is drawn once (U(m)); a sample outside the limits redraws
    # only its noise, so the mixture weights stay uniform.
    which = rng.integers(0, n, size=config.num_samples)
    todo = np.arange(config.num_samples)
    for _ in range(MAX_REDRAW_ROUNDS):
        k = len(todo)
        cand = (demos[which[todo]] + smooth_noise(rng, k, t, d, config.stomp_variance_rad2)
                + goal_perturbations(rng, k, t, goal_std))
        ok = np.all(robot.within_limits(cand), axis=1)
        out[todo[ok]] = cand[ok]
        todo = todo[~ok]
        if len(todo) == 0:
            break
    else:
        raise InvalidArgumentError(
            f"augmentation keeps leaving the joint limits ({len(todo)} samples left after {MAX_REDRAW_ROUNDS} "
            "rounds): reduce goal_std_rad or stomp_variance_rad2", field="augmentation")
    goals = robot.fk(out[:, -1])
    return out, goals, which

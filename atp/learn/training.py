"""Training the goal-conditioned joint VAE: the paper's objective (eq. 5-6) with Dupont's
capacity-controlled KL terms.

    loss = -log p(xi | z, c, x_g)                      Gaussian, std `recon_std` in normalised units
         + gamma |KL(q(z|xi) || N(0, I)) - C_z(t)|
         + gamma |KL(q(c|xi) || U(K))    - C_c(t)|
         - log q(x_g | xi)                             Gaussian, unit std in normalised units

C(t) rises linearly from 0 to its maximum (Dupont's schedule), each capacity on its own ramp.

Optional terms, off by default (the paper's objective), each measured in bench/grouping_seeds:
    + gamma |I_batch(xi; c) - C_I(t)|        capacity_discrete_mi_max_nats
    + |FK(q_T) - x_g|^2 / (2 s^2)           goal_fk_std_m (reconstructions; and, with goal_fk_prior,
                                             decodes of z ~ N(0, I), c ~ U(K) at the batch's goals)
    - w log q(c = k(xi) | xi)                kind_weight, with the kinds found from the demonstrations
recon_std = 0.03 (not 0.01) is what lets the capacities bind at gamma = 30: with 0.01 the KL sits
above C all along, and an L1 term above its target has the same gradient whatever C is.
Shapes: samples (S, T, D) rad, goals (S, 3) m.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field

import numpy as np
import torch
from torch.nn import functional as F

from atp.constants import CAPACITY_DISCRETE_MAX_NATS, PAPER_BATCH, PAPER_EPOCHS
from atp.errors import InvalidArgumentError
from atp.learn.model import EPS, JointVAE


@dataclass(frozen=True)
class TrainConfig:
    epochs: int = PAPER_EPOCHS
    batch_size: int = PAPER_BATCH
    learning_rate: float = 1e-3
    gamma: float = 30.0
    capacity_continuous_max_nats: float = 5.0
    capacity_discrete_max_nats: float = CAPACITY_DISCRETE_MAX_NATS
    capacity_ramp_fraction: float = 0.5           # C_z reaches its maximum after this fraction of steps
    capacity_discrete_ramp_fraction: float | None = None   # C_c's; None: the same as C_z's
    capacity_continuous_delay_fraction: float = 0.0      # C_z stays 0 for this fraction of steps first
    # Optional (not in the paper): a capacity on the batch estimate of the mutual information
    # I(xi; c) = H(mean q(c|xi)) - mean H(q(c|xi)). The per-sample KL above bounds it from above but
    # is ln K for any hard code, however many codes are used; this term sets how many are:
    # C = ln(number of motion types). None: off (the paper's objective).
    capacity_discrete_mi_max_nats: float | None = None
    # Optional (not in the paper): a Gaussian term on the decoded goal's end-effector position,
    # -log N(FK(q_T of the reconstruction); x_g, std^2), through a differentiable FK. None: off.
    goal_fk_std_m: float | None = None
    # ... and the same on decodes of prior samples (z ~ N(0, I), c uniform) at the batch's goals,
    # which is how the planner uses the decoder.
    goal_fk_prior: bool = False
    # The prior decodes have no reconstruction to anchor them: with the FK term alone the decoder
    # learnt to jump the last waypoint to another IK branch (j1 by 2.9 rad in one step). A Gaussian
    # on their second differences (normalised units) keeps them smooth.
    goal_fk_prior_smooth_std: float = 0.01
    # ... and a hinge on their waypoint steps beyond this (rad, any joint): the second differences alone let
    # a decoder with the goal term jump its last waypoints to another IK branch (3 rad in one step, planned
    # trajectories with it; bench.generalization's goal_fk variant); on the reconstructions as well, whose
    # last waypoint the FK term pulled onto another branch too (the benchmark family, seed 1). None: off.
    goal_fk_prior_max_step_rad: float | None = 0.2
    # The goal term (and its smoothing and hinge) weighted from 0 to 1 over this fraction of training: at
    # full weight from the start it fixed the arm's mirrored IK branch before the reconstruction had taken
    # the demonstrations' (the benchmark family, seed 1: reconstruction loss 8180 against 200, raw goal
    # error 5.9 cm); the FK term is a barrier between branches, so it comes once the branch is set. 0: off.
    goal_fk_ramp_fraction: float = 0.2
    # Optional (not in the paper): with the kinds of the demonstrations found from the data
    # (atp.learn.kinds, --motion-types auto), a cross-entropy -log q(c = kind | xi) on every augmented sample
    # (its demonstration's kind), times this weight, so that the codes line up with the kinds. None: off.
    kind_weight: float | None = None
    recon_std: float = 0.03            # normalised joint units (1 = half the joint range)
    goal_regression_weight: float = 1.0
    seed: int = 0
    threads: int = 1                   # measured: 1 thread is faster than 2 for these layer sizes

    def __post_init__(self):
        if self.epochs < 1 or self.batch_size < 1:
            raise InvalidArgumentError("epochs and batch_size must be at least 1", field="train")
        if not 0 < self.capacity_ramp_fraction <= 1:
            raise InvalidArgumentError("capacity_ramp_fraction must be in (0, 1]", field="capacity_ramp_fraction")
        if not 0 <= self.goal_fk_ramp_fraction <= 1:
            raise InvalidArgumentError("goal_fk_ramp_fraction must be in [0, 1]", field="goal_fk_ramp_fraction")

    def to_dict(self) -> dict:
        return asdict(self)


# The schedule that goes with a number of motion types (measured in bench/grouping_seeds: the paper's
# grouping in 4 of 5 seeds against 1 of 5 for the paper's objective): c alone carries information for
# the first 30 % of training (C_z held at 0) while its capacity rises over the first 10 %, so the
# codes settle on the split that explains the most; then z opens for the variation within a type.
MOTION_TYPES_DISCRETE_RAMP_FRACTION = 0.1
MOTION_TYPES_CONTINUOUS_DELAY_FRACTION = 0.3
KIND_WEIGHT = 30.0          # the kind term's weight: as the capacities' gamma (measured: docs/decisions.md)
# With the kinds found, c carries the kind and z only what differs within a kind at a goal: z's capacity is
# this instead of capacity_continuous_max_nats' 5. Forced to carry 5 nats, z fills up with the goal, and a
# demonstration's z decoded at another goal pulls the plan back towards the demonstration
# (bench/bench_family.py, bench/generalization.py; docs/decisions.md).
KINDS_CAPACITY_CONTINUOUS_NATS = 1.0


def motion_types_overrides(motion_types: int, kinds_found: bool = False) -> dict:
    """TrainConfig fields for a known number of motion types: a capacity of ln(motion_types) on the
    mutual information I(xi; c), with the schedule above; kinds_found (--motion-types auto: the kinds found
    from the demonstrations, atp.learn.kinds): the kind term too, and z's capacity
    KINDS_CAPACITY_CONTINUOUS_NATS."""
    if motion_types < 2:
        raise InvalidArgumentError("motion_types must be at least 2", field="motion_types")
    out = {"capacity_discrete_mi_max_nats": math.log(motion_types),
           "capacity_discrete_ramp_fraction": MOTION_TYPES_DISCRETE_RAMP_FRACTION,
           "capacity_continuous_delay_fraction": MOTION_TYPES_CONTINUOUS_DELAY_FRACTION}
    if kinds_found:
        out["kind_weight"] = KIND_WEIGHT
        out["capacity_continuous_max_nats"] = KINDS_CAPACITY_CONTINUOUS_NATS
    return out


@dataclass
class TrainHistory:
    """Per epoch: mean loss, KL of each continuous channel (nats), KL of c (nats), recon loss."""

    loss: list[float] = field(default_factory=list)
    recon: list[float] = field(default_factory=list)
    kl_continuous: list[list[float]] = field(default_factory=list)
    kl_discrete: list[float] = field(default_factory=list)
    seconds: float = 0.0

    def to_dict(self) -> dict:
        return asdict(self)

    def add_epoch(self, mean: list[float]) -> None:
        """One epoch's means: [loss, recon, kl_c, kl_z per channel...]."""
        self.loss.append(mean[0])
        self.recon.append(mean[1])
        self.kl_discrete.append(mean[2])
        self.kl_continuous.append(mean[3:])


def kl_continuous_per_channel(mu: torch.Tensor, logvar: torch.Tensor, std: torch.Tensor) -> torch.Tensor:
    """KL(N(mu, std^2) || N(0, 1)) per channel, averaged over the batch; std = exp(logvar / 2), the
    reparametrization's, passed in so it is computed once. (B, Z) x3 -> (Z,)."""
    return 0.5 * (mu * mu + std * std - 1.0 - logvar).mean(dim=0)


def mean_negative_entropy(probs: torch.Tensor, log_probs: torch.Tensor) -> torch.Tensor:
    """-mean H(q(c|xi)) from q and log q, both (B, K) -> ()."""
    return (probs * log_probs).sum(dim=1).mean()


def kl_discrete(log_probs: torch.Tensor) -> torch.Tensor:
    """KL(q(c|xi) || U(K)) = log K - H(q(c|xi)), averaged over the batch. log q (B, K) -> ()."""
    return mean_negative_entropy(log_probs.exp(), log_probs) + math.log(log_probs.shape[1])


def train(model: JointVAE, samples: np.ndarray, goals: np.ndarray, config: TrainConfig, progress=None,
          robot=None, kinds: np.ndarray | None = None) -> TrainHistory:
    """Train `model` in place. progress(epoch, epochs, stats dict) is called once per epoch. `robot`
    (atp.robot.kinematics.Robot) is needed by the goal term only (config.goal_fk_std_m); kinds (S,) int, the
    kind of each sample, by the kind term only (config.kind_weight)."""
    if (config.kind_weight is not None) != (kinds is not None):
        raise InvalidArgumentError("the kind term needs both kind_weight and the samples' kinds", field="kinds")
    torch.manual_seed(config.seed)
    gen = torch.Generator().manual_seed(config.seed)
    prev_threads = torch.get_num_threads()
    torch.set_num_threads(config.threads)
    # Denormal floats in small gradients slow the matrix products by ~10%; flushing them changes
    # nothing measurable in the result.
    torch.set_flush_denormal(True)
    try:
        return _train(model, samples, goals, config, progress, gen, robot, kinds)
    finally:
        torch.set_flush_denormal(False)
        torch.set_num_threads(prev_threads)


class _GoalTerm:
    """The optional goal term (TrainConfig.goal_fk_std_m): the end-effector position of the decoded last
    waypoint against the goal, by differentiable FK of the robot's chain, on the reconstructions and (with
    goal_fk_prior) on decodes of latents drawn from the prior, with a smoothness term on those."""

    def __init__(self, config, robot, model, goals: np.ndarray):
        from atp.robot.torch_kinematics import TorchChainFK

        if robot is None:
            raise InvalidArgumentError("the goal term (goal_fk_std_m) needs the robot", field="robot")
        self.fk = TorchChainFK(robot.chain)
        self.fk_scale = 0.5 / config.goal_fk_std_m**2
        self.smooth_scale = 0.5 / config.goal_fk_prior_smooth_std**2
        self.max_step = config.goal_fk_prior_max_step_rad
        self.half_range = model.normalizer.joint_half_range
        self.g_phys_all = torch.as_tensor(goals, dtype=torch.float32)
        self.t_wp, self.dof = model.config.num_waypoints, model.config.dof

    @classmethod
    def of(cls, config, robot, model, goals: np.ndarray) -> "_GoalTerm | None":
        return None if config.goal_fk_std_m is None else cls(config, robot, model, goals)

    def draw(self, perm: torch.Tensor, n: int, z_dim: int, k_dim: int, gen: torch.Generator) -> None:
        """The epoch's goals in its order (n, 3) and its prior latents, drawn after the epoch's other noise."""
        self.gp_ep = self.g_phys_all[perm]
        self.prior_z = torch.randn((n, z_dim), generator=gen)
        self.prior_c = F.one_hot(torch.randint(0, k_dim, (n,), generator=gen), k_dim).float()

    def terms(self, model, x_hat: torch.Tensor, g: torch.Tensor, sl: slice, with_prior: bool) -> list[torch.Tensor]:
        """The terms of one batch, to add to the loss in turn: x_hat (B, T D) normalised reconstructions, g (B, 3)
        normalised goals."""
        dof, out = self.dof, []
        parts = [x_hat[:, -dof:]]
        if self.max_step is not None:
            # the reconstructions too: the goal term alone can pull an encoded demonstration's last
            # waypoint onto another IK branch (a 2.9 rad step on the benchmark family, seed 1)
            out.append(self.smooth_scale * step_hinge(x_hat.view(-1, self.t_wp, dof), self.half_range,
                                                      self.max_step).mean())
        if with_prior:
            prior = model.decode_normalized(self.prior_z[sl], self.prior_c[sl], g)
            pv = prior.view(-1, self.t_wp, dof)
            acc = pv[:, 2:] - 2 * pv[:, 1:-1] + pv[:, :-2]
            out.append(self.smooth_scale * acc.pow(2).sum(dim=(1, 2)).mean())
            if self.max_step is not None:
                out.append(self.smooth_scale * step_hinge(pv, self.half_range, self.max_step).mean())
            parts.append(prior[:, -dof:])
        q_last = model.normalizer.joints_inv(torch.cat(parts) if len(parts) > 1 else parts[0])
        target = self.gp_ep[sl].repeat(len(parts), 1)
        weight = self.fk_scale * len(parts)
        return out + [weight * (self.fk(q_last) - target).pow(2).sum(dim=1).mean()]


def step_hinge(xi: torch.Tensor, half_range: torch.Tensor, max_step_rad: float) -> torch.Tensor:
    """sum over waypoints and joints of ((|step| - max_step_rad)_+ / max_step_rad)^2 for trajectories xi
    (B, T, D) in normalised joint units (half_range (D,) rad per unit) -> (B,): 0 for steps within max_step."""
    step = (xi[:, 1:] - xi[:, :-1]).abs() * half_range
    return (F.relu(step - max_step_rad) / max_step_rad).pow(2).sum(dim=(1, 2))


def _train(model, samples, goals, config, progress, gen, robot, kinds) -> TrainHistory:
    norm = model.normalizer
    with torch.no_grad():
        x_all = norm.joints(torch.as_tensor(samples, dtype=torch.float32)).reshape(len(samples), -1)
        g_all = norm.goal(torch.as_tensor(goals, dtype=torch.float32))
    k_all = None if kinds is None else torch.as_tensor(np.asarray(kinds), dtype=torch.long)
    n = x_all.shape[0]
    steps_per_epoch = math.ceil(n / config.batch_size)
    total_steps = steps_per_epoch * config.epochs
    ramp_z = max(1, int(config.capacity_ramp_fraction * total_steps))
    delay_z = int(config.capacity_continuous_delay_fraction * total_steps)
    ramp_fk = int(config.goal_fk_ramp_fraction * total_steps)
    ramp_c_frac = config.capacity_discrete_ramp_fraction
    ramp_c = max(1, int((config.capacity_ramp_fraction if ramp_c_frac is None else ramp_c_frac) * total_steps))
    recon_scale = 0.5 / config.recon_std**2
    opt = torch.optim.Adam(model.parameters(), lr=config.learning_rate, fused=True)
    history = TrainHistory()
    z_dim, k_dim = model.config.latent_continuous, model.config.latent_discrete
    inv_temperature = 1.0 / model.config.temperature
    log_k = math.log(k_dim)
    bs = config.batch_size
    mi_max = config.capacity_discrete_mi_max_nats
    fk = _GoalTerm.of(config, robot, model, goals)
    step = 0
    t0 = time.perf_counter()
    model.train()
    for epoch in range(config.epochs):
        # One permutation and one draw of all the epoch's noise; batches are then contiguous slices
        # (per-op overhead, not arithmetic, dominates a step of these small layers).
        perm = torch.randperm(n, generator=gen)
        x_ep, g_ep = x_all[perm], g_all[perm]
        k_ep = None if k_all is None else k_all[perm]
        eps_ep = torch.randn((n, z_dim), generator=gen)
        u = torch.rand((n, k_dim), generator=gen)
        gumbel_ep = -torch.log(-torch.log(u + EPS) + EPS)
        if fk is not None:
            fk.draw(perm, n, z_dim, k_dim, gen)
        logs = []
        for b in range(steps_per_epoch):
            sl = slice(b * bs, (b + 1) * bs)
            x, g = x_ep[sl], g_ep[sl]
            cap_z = min(1.0, max(0, step - delay_z) / ramp_z) * config.capacity_continuous_max_nats
            cap_c = min(1.0, step / ramp_c) * config.capacity_discrete_max_nats

            mu, logvar, logits, goal_pred = model.encode_normalized(x)
            std = torch.exp(0.5 * logvar)
            z = mu + eps_ep[sl] * std
            log_probs = F.log_softmax(logits, dim=1)
            c = F.softmax((logits + gumbel_ep[sl]) * inv_temperature, dim=1)
            x_hat = model.decode_normalized(z, c, g)

            recon = recon_scale * (x_hat - x).pow(2).sum(dim=1).mean()
            kl_z = kl_continuous_per_channel(mu, logvar, std)                    # (Z,)
            probs = log_probs.exp()
            neg_entropy = mean_negative_entropy(probs, log_probs)
            kl_c = neg_entropy + log_k                                          # kl_discrete, sharing -H
            goal_nll = 0.5 * (goal_pred - g).pow(2).sum(dim=1).mean()
            loss = (recon + config.gamma * (kl_z.sum() - cap_z).abs() + config.gamma * (kl_c - cap_c).abs()
                    + config.goal_regression_weight * goal_nll)
            if fk is not None:
                fk_weight = min(1.0, step / ramp_fk) if ramp_fk else 1.0
                for term in fk.terms(model, x_hat, g, sl, config.goal_fk_prior):
                    loss = loss + fk_weight * term
            if k_ep is not None:
                loss = loss + config.kind_weight * F.nll_loss(log_probs, k_ep[sl])
            if mi_max is not None:
                marginal = probs.mean(dim=0)
                mutual_info = -(marginal * torch.log(marginal + EPS)).sum() + neg_entropy
                loss = loss + config.gamma * (mutual_info - min(1.0, step / ramp_c) * mi_max).abs()

            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            step += 1
            logs.append(torch.cat([torch.stack([loss, recon, kl_c]), kl_z]).detach())
        mean = torch.stack(logs).mean(dim=0).tolist()
        history.add_epoch(mean)
        if progress is not None:
            progress(epoch + 1, config.epochs, {"loss": mean[0], "recon": mean[1], "kl_c": mean[2],
                                                "kl_z": history.kl_continuous[-1]})
    model.eval()
    history.seconds = time.perf_counter() - t0
    return history

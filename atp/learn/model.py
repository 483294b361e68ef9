"""The goal-conditioned joint VAE (Dupont 2018, extended by the paper with x_g).

    encoder  q(z, c, x_g | xi):  (T*D) -> 300 -> 200 -> [mu (Z), log var (Z), logits (K), x_g mean (P)]
    decoder  p(xi | z, c, x_g):  (Z + K + P) -> 200 -> 300 -> (T*D)

Inputs are normalised at the boundary (`Normalizer`): joints by their range to [-1, 1], goals by
the training set's mean and standard deviation. Everything inside works in normalised units.
Shapes: xi (B, T, D) rad; z (B, Z); c (B, K) one-hot or relaxed; x_g (B, P=3) m.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn
from torch.nn import functional as F

from atp.constants import DECODER_HIDDEN, ENCODER_HIDDEN, GUMBEL_TEMPERATURE, LATENT_CONTINUOUS, LATENT_DISCRETE

GOAL_DIM = 3
EPS = 1e-12


@dataclass(frozen=True)
class ModelConfig:
    num_waypoints: int
    dof: int
    latent_continuous: int = LATENT_CONTINUOUS
    latent_discrete: int = LATENT_DISCRETE
    encoder_hidden: tuple[int, ...] = ENCODER_HIDDEN
    decoder_hidden: tuple[int, ...] = DECODER_HIDDEN
    temperature: float = GUMBEL_TEMPERATURE

    def to_dict(self) -> dict:
        d = asdict(self)
        d["encoder_hidden"] = list(self.encoder_hidden)
        d["decoder_hidden"] = list(self.decoder_hidden)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "ModelConfig":
        d = dict(d)
        d["encoder_hidden"] = tuple(d["encoder_hidden"])
        d["decoder_hidden"] = tuple(d["decoder_hidden"])
        return cls(**d)


class Normalizer(nn.Module):
    """Maps joints to [-1, 1] by the robot's joint range and goals to zero mean, unit std.

    joint_center, joint_half_range: (D,) rad; goal_mean, goal_std: (P,) m. Stored as buffers, so they
    travel with the weights.
    """

    def __init__(self, joint_center, joint_half_range, goal_mean, goal_std):
        super().__init__()
        f = torch.float32
        self.register_buffer("joint_center", torch.as_tensor(joint_center, dtype=f))
        self.register_buffer("joint_half_range", torch.as_tensor(joint_half_range, dtype=f))
        self.register_buffer("goal_mean", torch.as_tensor(goal_mean, dtype=f))
        self.register_buffer("goal_std", torch.as_tensor(goal_std, dtype=f))

    def joints(self, xi: torch.Tensor) -> torch.Tensor:
        return (xi - self.joint_center) / self.joint_half_range

    def joints_inv(self, u: torch.Tensor) -> torch.Tensor:
        return u * self.joint_half_range + self.joint_center

    def goal(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.goal_mean) / self.goal_std

    def goal_inv(self, u: torch.Tensor) -> torch.Tensor:
        return u * self.goal_std + self.goal_mean


def _mlp(sizes: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


class JointVAE(nn.Module):
    def __init__(self, config: ModelConfig, normalizer: Normalizer):
        super().__init__()
        self.config = config
        self.normalizer = normalizer
        n_in = config.num_waypoints * config.dof
        z, k = config.latent_continuous, config.latent_discrete
        self.encoder = _mlp([n_in, *config.encoder_hidden, 2 * z + k + GOAL_DIM])
        self.decoder = _mlp([z + k + GOAL_DIM, *config.decoder_hidden, n_in])

    # --- normalised-space pieces (used by training) --------------------------------------------
    def encode_normalized(self, u: torch.Tensor):
        """u (B, T*D) normalised -> (mu (B, Z), logvar (B, Z), logits (B, K), goal_pred (B, P) normalised)."""
        z, k = self.config.latent_continuous, self.config.latent_discrete
        h = self.encoder(u)
        return h[:, :z], h[:, z:2 * z], h[:, 2 * z:2 * z + k], h[:, 2 * z + k:]

    def decode_normalized(self, z: torch.Tensor, c: torch.Tensor, goal_u: torch.Tensor) -> torch.Tensor:
        """(B, Z), (B, K), (B, P) normalised -> (B, T*D) normalised."""
        return self.decoder(torch.cat([z, c, goal_u], dim=1))

    # --- physical units (used by planning) -----------------------------------------------------
    @torch.no_grad()
    def decode(self, goal: torch.Tensor, c: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """goal (B, 3) m, c (B, K) one-hot, z (B, Z) -> xi (B, T, D) rad."""
        u = self.decode_normalized(z, c, self.normalizer.goal(goal))
        return self.normalizer.joints_inv(u.view(-1, self.config.num_waypoints, self.config.dof))

    @torch.no_grad()
    def encode(self, xi: torch.Tensor):
        """xi (B, T, D) rad -> (c_probs (B, K), z mean (B, Z), predicted goal (B, 3) m)."""
        u = self.normalizer.joints(xi).reshape(xi.shape[0], -1)
        mu, _, logits, goal_u = self.encode_normalized(u)
        return F.softmax(logits, dim=1), mu, self.normalizer.goal_inv(goal_u)

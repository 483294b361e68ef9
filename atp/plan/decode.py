"""The decode stage of a plan: (goal, c, z) -> a trajectory, with the model's own decoder weights.

Shapes: goals (B, 3) m; codes (B,) int; z (B, Z); xi (B, T, D) rad.
"""

from __future__ import annotations

import numpy as np
import torch


class NumpyDecoder:
    """The decoder's forward pass in float64 numpy, from the model's own weights: at the batch sizes
    of a service (1-64) torch's per-call overhead is most of a decode. Tested against the model."""

    def __init__(self, model):
        layers = [m for m in model.decoder if isinstance(m, torch.nn.Linear)]
        self.weights = [(m.weight.detach().double().numpy().T.copy(), m.bias.detach().double().numpy().copy())
                        for m in layers]
        n = model.normalizer
        self.goal_mean, self.goal_std = n.goal_mean.double().numpy(), n.goal_std.double().numpy()
        self.center, self.half = n.joint_center.double().numpy(), n.joint_half_range.double().numpy()
        self.k = model.config.latent_discrete
        self.shape = (model.config.num_waypoints, model.config.dof)

    def __call__(self, goals: np.ndarray, codes: np.ndarray, z: np.ndarray) -> np.ndarray:
        """goals (B, 3) m, codes (B,) int, z (B, Z) -> xi (B, T, D) rad."""
        h = np.concatenate([z, np.eye(self.k)[codes], (goals - self.goal_mean) / self.goal_std], axis=1)
        for i, (w, b) in enumerate(self.weights):
            h = h @ w + b
            if i < len(self.weights) - 1:
                np.maximum(h, 0.0, out=h)
        return h.reshape(-1, *self.shape) * self.half + self.center

"""Evaluating a trained model: latent codes of the demonstrations, informative channels, decoder
goal error over a set of goals (the model's goal region: atp/region.py), traversals. Pure functions of
the model and arrays.

Shapes: demos (N, T, D) rad; goals (G, 3) m; codes (N,) int; z (N, Z).
"""

from __future__ import annotations

import numpy as np
import torch

from atp.kinematics import Robot
from atp.model import JointVAE

INFORMATIVE_KL_NATS = 0.5      # a continuous channel with more KL than this carries information


def demo_latents(model: JointVAE, demos: np.ndarray) -> dict:
    """The encoder's reading of each demonstration: c probabilities (N, K), code (N,), z mean (N, Z)."""
    probs, z, goal = model.encode(torch.as_tensor(demos, dtype=torch.float32))
    return {"c_probs": probs.numpy(), "codes": probs.argmax(dim=1).numpy(), "z": z.numpy(),
            "predicted_goal": goal.numpy()}


def informative_channels(kl_per_channel, threshold: float = INFORMATIVE_KL_NATS) -> int:
    return int(np.sum(np.asarray(kl_per_channel) > threshold))


def paired_grouping(codes) -> bool:
    """The paper's grouping for demos ordered (bottle, bottle, bag, bag): each pair shares a code,
    and the two pairs' codes differ."""
    c = list(codes)
    return len(c) == 4 and c[0] == c[1] and c[2] == c[3] and c[0] != c[2]


def one_hot(codes, k: int) -> torch.Tensor:
    codes = torch.as_tensor(np.asarray(codes), dtype=torch.long)
    return torch.nn.functional.one_hot(codes, k).float()


def decode(model: JointVAE, goals: np.ndarray, codes, z: np.ndarray) -> np.ndarray:
    """Decode (G, 3) goals with codes (G,) and z (G, Z) -> (G, T, D) rad, float64."""
    out = model.decode(torch.as_tensor(goals, dtype=torch.float32), one_hot(codes, model.config.latent_discrete),
                       torch.as_tensor(z, dtype=torch.float32))
    return out.double().numpy()


def decode_per_code(model: JointVAE, goals: np.ndarray, codes) -> np.ndarray:
    """Decodes at z = 0 of every goal (G, 3) with every code -> (len(codes), G, T, D) rad."""
    zeros = np.zeros((len(goals), model.config.latent_continuous))
    return np.stack([decode(model, goals, np.full(len(goals), k), zeros) for k in codes])


def raw_goal_errors(robot: Robot, decodes: np.ndarray, goals: np.ndarray) -> np.ndarray:
    """Decoder-only end-effector error at the last waypoint. decodes (C, G, T, D), goals (G, 3) -> (C, G) m."""
    return np.linalg.norm(robot.fk(decodes[:, :, -1]) - goals, axis=-1)


def traversal(model: JointVAE, goal, code: int, channel: int, values) -> np.ndarray:
    """Trajectories for z = values on one channel, the others 0 -> (V, T, D)."""
    values = np.asarray(values, dtype=np.float64)
    z = np.zeros((len(values), model.config.latent_continuous))
    z[:, channel] = values
    goals = np.repeat(np.asarray(goal, dtype=np.float64)[None], len(values), 0)
    return decode(model, goals, np.full(len(values), code), z)

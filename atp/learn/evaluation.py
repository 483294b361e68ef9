"""Evaluating a trained model: latent codes of the demonstrations, informative channels, decoder
goal error over a set of goals (the model's goal region: atp/learn/region.py), traversals. Pure functions of
the model and arrays.

Shapes: demos (N, T, D) rad; goals (G, 3) m; codes (N,) int; z (N, Z).
"""

from __future__ import annotations

import numpy as np
import torch

from atp.robot.kinematics import Robot
from atp.learn.model import JointVAE

INFORMATIVE_KL_NATS = 0.5      # a continuous channel with more KL than this carries information
# The continuous code's values a user reaches (the tuning page's sliders span +-3): the shape check of a
# report decodes each channel at these, the others 0.
SHAPE_CHECK_Z = (-3.0, -2.0, -1.0, 0.0, 1.0, 2.0, 3.0)
# A joint change between two waypoints of a decode larger than this is a jump (to another IK branch, rad);
# the paper's demonstrations' largest step is 0.13 rad.
DECODE_JUMP_RAD = 1.0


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


def decode_along_channels(model: JointVAE, goals: np.ndarray, codes, values=SHAPE_CHECK_Z) -> np.ndarray:
    """Decodes of every goal (G, 3) with every code, one continuous channel at each of values (V,), the
    others 0 -> (len(codes), Z, V, G, T, D) rad."""
    goals = np.asarray(goals, dtype=np.float64)
    values = np.asarray(values, dtype=np.float64)
    zdim, g, v = model.config.latent_continuous, len(goals), len(values)
    z = np.zeros((zdim, v, g, zdim))
    z[np.arange(zdim), :, :, np.arange(zdim)] = values[None, :, None]
    z = z.reshape(-1, zdim)
    rep = np.tile(goals, (zdim * v, 1))
    out = [decode(model, rep, np.full(len(rep), k), z) for k in codes]
    return np.stack(out).reshape(len(out), zdim, v, g, *out[0].shape[1:])


def largest_step(decodes: np.ndarray) -> tuple[float, tuple[int, ...]]:
    """The largest joint change between two consecutive waypoints of decodes (..., T, D) rad, and where:
    (its value rad, the index (..., t, d) of the step's first waypoint t and joint d)."""
    steps = np.abs(np.diff(decodes, axis=-2))
    idx = np.unravel_index(int(np.argmax(steps)), steps.shape)
    return float(steps[idx]), tuple(int(i) for i in idx)


def describe_jump(shape_check: dict, joint_names) -> str | None:
    """A warning for a report's `decoded_max_step_over_z` whose step exceeds DECODE_JUMP_RAD, else None."""
    s = shape_check
    if s["max_rad"] <= DECODE_JUMP_RAD:
        return None
    return (f"the decoder jumps: joint {joint_names[s['joint']]} changes by {s['max_rad']:.2f} rad between "
            f"waypoints {s['waypoint']} and {s['waypoint'] + 1} (c = {s['c']}, z{s['channel']} = {s['z']:+g}, "
            f"goal {s['goal_m']} m): plans there break velocity limits (the demonstrations' steps are ~0.1 rad)")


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

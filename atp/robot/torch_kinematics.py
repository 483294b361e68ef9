"""Differentiable end-effector position in torch, from the same compiled chain as atp.robot.kinematics
(tested against it), for training losses on the decoder's goal: a handful of batched (B, 4, 4)
products, cheap next to a training step, where a pytorch-kinematics call costs ~1 ms of overhead.

Shapes: q (B, D) rad -> (B, 3) m.
"""

from __future__ import annotations

import torch

from atp.robot.kinematics import CompiledChain


class TorchChainFK(torch.nn.Module):
    def __init__(self, chain: CompiledChain, dtype=torch.float32):
        super().__init__()
        self.register_buffer("static", torch.as_tensor(chain.static, dtype=dtype))   # (D, 4, 4)
        self.register_buffer("axes", torch.as_tensor(chain.axes, dtype=dtype))       # (D, 3)
        self.register_buffer("tail", torch.as_tensor(chain.tail, dtype=dtype))       # (4, 4)
        k = torch.zeros(chain.dof, 3, 3, dtype=dtype)
        a = self.axes
        k[:, 0, 1], k[:, 0, 2], k[:, 1, 2] = -a[:, 2], a[:, 1], -a[:, 0]
        k[:, 1, 0], k[:, 2, 0], k[:, 2, 1] = a[:, 2], -a[:, 1], a[:, 0]
        srot = self.static[:, :3, :3]
        self.register_buffer("static_rot", srot)
        self.register_buffer("static_rot_skew", srot @ k)
        self.register_buffer("static_rot_skew2", srot @ k @ k)

    def forward(self, q: torch.Tensor) -> torch.Tensor:
        s, c = torch.sin(q)[..., None, None], torch.cos(q)[..., None, None]
        # S_i[:3, :3] R_i(q_i) for every joint at once: (B, D, 3, 3).
        rot = self.static_rot + s * self.static_rot_skew + (1 - c) * self.static_rot_skew2
        pos = self.static[0, :3, 3].expand(q.shape[0], 3)
        r = rot[:, 0]
        for i in range(1, q.shape[1]):
            pos = pos + r @ self.static[i, :3, 3]
            r = r @ rot[:, i]
        return pos + r @ self.tail[:3, 3]

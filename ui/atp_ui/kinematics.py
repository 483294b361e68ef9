"""Hand paths for drawing: batched forward kinematics of the chain base -> tip of a URDF parsed by
yourdfpy. yourdfpy's own scene-graph update costs ~0.3 ms a configuration (14 ms for a 50-waypoint plan,
most of the page's latency budget); the chain product here takes a few microseconds per waypoint. The
page cannot import atp's kinematics (no torch, no core): tests check this against it.

Shapes: q (B, D) radians in `joint_names` order; positions (B, 3) metres in the URDF's base frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

REVOLUTE = ("revolute", "continuous")
PRISMATIC = ("prismatic",)


@dataclass(frozen=True)
class ChainStep:
    """One joint of the chain: origin (4, 4) parent -> joint frame; axis (3,) unit, joint frame;
    kind 'revolute' | 'prismatic' | 'fixed'; index into q (None: held at 0)."""

    origin: np.ndarray
    axis: np.ndarray
    kind: str
    index: int | None


def _skew(a: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


class ChainFK:
    """Tip positions of a serial chain. Build with from_urdf()."""

    def __init__(self, steps: list[ChainStep], dof: int):
        self.steps = steps
        self.dof = dof

    @classmethod
    def from_urdf(cls, urdf, tip_link: str, joint_names) -> "ChainFK":
        """urdf: a yourdfpy.URDF; the chain from its base link to tip_link; joint_names (D,) the order of
        q. Joints on the chain that are not in joint_names are held at 0."""
        by_child = {j.child: j for j in urdf.joint_map.values()}
        if tip_link not in urdf.link_map:
            raise ValueError(f"tip link {tip_link!r} is not a link of the URDF ({sorted(urdf.link_map)})")
        chain, link = [], tip_link
        while link in by_child:
            j = by_child[link]
            chain.append(j)
            link = j.parent
        chain.reverse()
        index = {n: i for i, n in enumerate(joint_names)}
        steps = []
        for j in chain:
            kind = "revolute" if j.type in REVOLUTE else "prismatic" if j.type in PRISMATIC else "fixed"
            axis = np.asarray(j.axis if j.axis is not None else (1.0, 0.0, 0.0), dtype=np.float64)
            if kind != "fixed":
                norm = float(np.linalg.norm(axis))
                if norm == 0.0:
                    raise ValueError(f"joint {j.name!r}: a {j.type} joint with a zero axis")
                axis = axis / norm
            origin = np.asarray(j.origin if j.origin is not None else np.eye(4), dtype=np.float64)
            steps.append(ChainStep(origin=origin, axis=axis, kind=kind,
                                   index=index.get(j.name) if kind != "fixed" else None))
        return cls(steps, len(joint_names))

    def positions(self, q) -> np.ndarray:
        """q (B, D) or (D,) radians -> tip positions (B, 3) or (3,) metres."""
        q = np.asarray(q, dtype=np.float64)
        single = q.ndim == 1
        qb = q[None] if single else q
        if qb.ndim != 2 or qb.shape[1] != self.dof:
            raise ValueError(f"q: expected shape (B, {self.dof}), got {q.shape}")
        b = qb.shape[0]
        t = np.broadcast_to(np.eye(4), (b, 4, 4)).copy()
        eye3 = np.eye(3)
        for s in self.steps:
            t = t @ s.origin
            if s.index is None:
                continue
            v = qb[:, s.index]
            local = np.broadcast_to(np.eye(4), (b, 4, 4)).copy()
            if s.kind == "revolute":
                k = _skew(s.axis)
                local[:, :3, :3] = (eye3 + np.sin(v)[:, None, None] * k
                                    + (1.0 - np.cos(v))[:, None, None] * (k @ k))
            else:
                local[:, :3, 3] = v[:, None] * s.axis
            t = t @ local
        out = t[:, :3, 3]
        return out[0] if single else out


def segments(path: np.ndarray) -> np.ndarray:
    """A polyline (N, 3) -> line segments (N - 1, 2, 3), as viser draws them."""
    path = np.asarray(path, dtype=np.float32)
    return np.stack([path[:-1], path[1:]], axis=1)

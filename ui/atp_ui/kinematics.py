"""Hand paths for drawing: batched forward kinematics of the chain base -> tip of a URDF parsed by
yourdfpy. yourdfpy's own scene-graph update costs ~0.3 ms a configuration (14 ms for a 50-waypoint plan,
most of the page's latency budget); the chain product here takes a few microseconds per waypoint. The
page cannot import atp's kinematics (no torch, no core): tests check this against it.

The arm itself is drawn per joint (atp_ui.arm): each joint's parent -> child transform, origin @ motion(q),
for every joint of the URDF (local_transforms), the same product without the chain.

Shapes: q (B, D) radians in `joint_names` order; positions (B, 3) metres in the URDF's base frame;
transforms (J, 4, 4).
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


def _kind(joint_type: str) -> str:
    return "revolute" if joint_type in REVOLUTE else "prismatic" if joint_type in PRISMATIC else "fixed"


def _unit_axis(joint) -> np.ndarray:
    axis = np.asarray(joint.axis if joint.axis is not None else (1.0, 0.0, 0.0), dtype=np.float64)
    if _kind(joint.type) != "fixed":
        norm = float(np.linalg.norm(axis))
        if norm == 0.0:
            raise ValueError(f"joint {joint.name!r}: a {joint.type} joint with a zero axis")
        axis = axis / norm
    return axis


def _origin(joint) -> np.ndarray:
    return np.asarray(joint.origin if joint.origin is not None else np.eye(4), dtype=np.float64)


def motion(kind: str, axis: np.ndarray, v: np.ndarray) -> np.ndarray:
    """The joint's own motion at values v (B,): (B, 4, 4) (rotation about / translation along axis (3,))."""
    local = np.broadcast_to(np.eye(4), (v.shape[0], 4, 4)).copy()
    if kind == "revolute":
        k = _skew(axis)
        local[:, :3, :3] = (np.eye(3) + np.sin(v)[:, None, None] * k
                            + (1.0 - np.cos(v))[:, None, None] * (k @ k))
    elif kind == "prismatic":
        local[:, :3, 3] = v[:, None] * axis
    return local


@dataclass(frozen=True)
class JointMotion:
    """One URDF joint for drawing: parent -> child = origin (4, 4) @ motion(value), value =
    multiplier * q[index] + offset (index None: the joint is not planned, value = offset; a mimic joint
    follows the joint it mimics)."""

    name: str
    parent: str
    child: str
    origin: np.ndarray
    axis: np.ndarray
    kind: str
    index: int | None
    multiplier: float = 1.0
    offset: float = 0.0


def joint_motions(urdf, joint_names) -> list[JointMotion]:
    """Every joint of a yourdfpy.URDF, in its joint order; joint_names (D,) the order of q."""
    index = {n: i for i, n in enumerate(joint_names)}
    out = []
    for j in urdf.joint_map.values():
        kind, idx, mult, off = _kind(j.type), index.get(j.name), 1.0, 0.0
        if getattr(j, "mimic", None) is not None and j.name not in index:
            idx = index.get(j.mimic.joint)
            mult = float(j.mimic.multiplier if j.mimic.multiplier is not None else 1.0)
            off = float(j.mimic.offset if j.mimic.offset is not None else 0.0)
        out.append(JointMotion(name=j.name, parent=j.parent, child=j.child, origin=_origin(j), axis=_unit_axis(j),
                               kind=kind, index=idx if kind != "fixed" else None, multiplier=mult, offset=off))
    return out


def local_transforms(motions: list[JointMotion], q) -> np.ndarray:
    """q (D,) radians -> each joint's parent -> child transform (J, 4, 4)."""
    q = np.asarray(q, dtype=np.float64)
    if q.ndim != 1:
        raise ValueError(f"q: expected shape (D,), got {q.shape}")
    out = np.empty((len(motions), 4, 4))
    for i, m in enumerate(motions):
        if m.kind == "fixed":
            out[i] = m.origin
            continue
        if m.index is not None and m.index >= q.shape[0]:
            raise ValueError(f"q: joint {m.name!r} reads q[{m.index}], q has {q.shape[0]} values")
        v = m.multiplier * (q[m.index] if m.index is not None else 0.0) + m.offset
        out[i] = m.origin @ motion(m.kind, m.axis, np.array([v]))[0]
    return out


class ChainFK:
    """Tip frames and positions of a serial chain. Build with from_urdf()."""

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
            kind = _kind(j.type)
            steps.append(ChainStep(origin=_origin(j), axis=_unit_axis(j), kind=kind,
                                   index=index.get(j.name) if kind != "fixed" else None))
        return cls(steps, len(joint_names))

    def poses(self, q) -> np.ndarray:
        """q (B, D) or (D,) radians -> tip frames (B, 4, 4) or (4, 4) in the base frame (metres)."""
        q = np.asarray(q, dtype=np.float64)
        single = q.ndim == 1
        qb = q[None] if single else q
        if qb.ndim != 2 or qb.shape[1] != self.dof:
            raise ValueError(f"q: expected shape (B, {self.dof}), got {q.shape}")
        b = qb.shape[0]
        t = np.broadcast_to(np.eye(4), (b, 4, 4)).copy()
        for s in self.steps:
            t = t @ s.origin
            if s.index is None:
                continue
            t = t @ motion(s.kind, s.axis, qb[:, s.index])
        return t[0] if single else t

    def positions(self, q) -> np.ndarray:
        """q (B, D) or (D,) radians -> tip positions (B, 3) or (3,) metres."""
        return self.poses(q)[..., :3, 3]


def segments(path: np.ndarray) -> np.ndarray:
    """A polyline (N, 3) -> line segments (N - 1, 2, 3), as viser draws them."""
    path = np.asarray(path, dtype=np.float32)
    return np.stack([path[:-1], path[1:]], axis=1)


def box_edges(box) -> np.ndarray:
    """An axis-aligned box (3, 2) [[lo, hi] per axis] -> its 12 edges as line segments (12, 2, 3)."""
    box = np.asarray(box, dtype=np.float64)
    corners = np.array([[box[0, i], box[1, j], box[2, k]] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    edges = [(a, b) for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1]
    return corners[np.array(edges)].astype(np.float32)


def grid_segments(half_size_m: float, cell_m: float, section_m: float) -> tuple[np.ndarray, np.ndarray]:
    """A square grid in the z = 0 plane, [-half, half]^2, a line every cell_m along x and along y:
    segments (2 N, 2, 3), N = 2 half / cell + 1, the x-parallel lines first; and (2 N,) bool, True for
    the lines on a multiple of section_m."""
    n = int(round(2.0 * half_size_m / cell_m)) + 1
    v = np.linspace(-half_size_m, half_size_m, n)
    h = np.full(n, half_size_m)
    zero = np.zeros(n)
    along_x = np.stack([np.stack([-h, v, zero], -1), np.stack([h, v, zero], -1)], axis=1)
    along_y = np.stack([np.stack([v, -h, zero], -1), np.stack([v, h, zero], -1)], axis=1)
    ratio = v / section_m
    section = np.isclose(ratio, np.round(ratio), atol=1e-6)
    return np.concatenate([along_x, along_y]).astype(np.float32), np.concatenate([section, section])


def wxyz_matrix(wxyz) -> np.ndarray:
    """A unit quaternion (w, x, y, z) (viser's order) -> (3, 3) rotation."""
    w, x, y, z = np.asarray(wxyz, dtype=np.float64) / np.linalg.norm(wxyz)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def matrix_wxyz(r) -> np.ndarray:
    """(3, 3) rotation -> unit quaternion (w, x, y, z), w >= 0."""
    m = np.asarray(r, dtype=np.float64)
    w = np.sqrt(max(0.0, 1.0 + np.trace(m))) / 2
    x = np.copysign(np.sqrt(max(0.0, 1.0 + m[0, 0] - m[1, 1] - m[2, 2])) / 2, m[2, 1] - m[1, 2])
    y = np.copysign(np.sqrt(max(0.0, 1.0 - m[0, 0] + m[1, 1] - m[2, 2])) / 2, m[0, 2] - m[2, 0])
    z = np.copysign(np.sqrt(max(0.0, 1.0 - m[0, 0] - m[1, 1] + m[2, 2])) / 2, m[1, 0] - m[0, 1])
    q = np.array([w, x, y, z])
    return q / np.linalg.norm(q)


"""The arm as spheres fitted to its URDF's collision geometry, for collision checks against obstacles.

Every collision element (box, cylinder, sphere, mesh) of every link that moves with the arm's chain
(`atp.robot.kinematics.link_placements`) is turned into a convex polytope in the frame of the chain joint it
moves with: a box's 8 corners, a cylinder's circumscribed 16-sided prism (it contains the cylinder), a
mesh's vertices (PyBullet collides with their convex hull); a link behind a prismatic joint off the
chain (the Panda's fingers) takes the hull over its whole travel. A URDF sphere is kept as it is.

Each polytope is covered by n spheres: centres along its principal axis, one per slab no longer than
the cross-section's half width, then moved to the middle of the piece they cover; each sphere's radius
is the farthest vertex of its piece, the polytope cut by the Voronoi planes between the centres
(`scipy.spatial.HalfspaceIntersection`), so the union of the spheres contains the polytope exactly
(not just its vertices): conservative by construction, tests check it against PyBullet's distances.

Shapes: S spheres; centers (S, 3) m in their joint's frame; acc (B, D, 4, 4) chain joint transforms.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
from scipy.optimize import linprog
from scipy.spatial import ConvexHull, HalfspaceIntersection

from atp.errors import InvalidArgumentError
from atp.robot.kinematics import Robot, link_placements

CYLINDER_PRISM_SIDES = 16           # sides of the prism that contains a cylinder
# A sphere covers a slab of the polytope along its principal axis at most this many times as long as
# the cross-section's half width: 1.0 inflates a cylinder's radius by at most sqrt(1.25) - 1 = 12 %.
SLAB_TO_HALF_WIDTH = 1.0
MAX_SPHERES_PER_ELEMENT = 12
CENTER_REFINE_ITERATIONS = 3
RADIUS_SAFETY_M = 1e-6              # added to every radius against rounding


class ArmGeometryError(InvalidArgumentError):
    """The robot's collision geometry cannot be modelled (a mesh that cannot be read)."""

    def __init__(self, message: str):
        super().__init__(message, field="constraints.obstacles")


@dataclass(frozen=True)
class ArmSpheres:
    """joint (S,) int in -1..D-1: the chain joint whose frame each sphere moves with (-1: the base);
    centers (S, 3) m in that frame; radii (S,) m; links (S,) the URDF link each covers."""

    joint: np.ndarray
    centers: np.ndarray
    radii: np.ndarray
    links: tuple[str, ...]

    @property
    def count(self) -> int:
        return len(self.radii)

    def __post_init__(self):
        # Spheres grouped by frame, padded: one batched product per call instead of a (B, S, 4, 4) gather.
        frames = np.unique(self.joint)
        per = max(int(np.sum(self.joint == j)) for j in frames)
        padded = np.zeros((len(frames), 3, per))
        slot = np.zeros(len(self.joint), dtype=int)
        for f, j in enumerate(frames):
            idx = np.flatnonzero(self.joint == j)
            padded[f, :, :len(idx)] = self.centers[idx].T
            slot[idx] = f * per + np.arange(len(idx))
        object.__setattr__(self, "_frames", frames)
        object.__setattr__(self, "_padded", padded)
        object.__setattr__(self, "_slot", slot)
        # The broad phase's groups (atp.kernels.collision.near_pairs): the spheres of one frame, in order
        # (members (S,), group g = members[start[g]:start[g + 1]]), and a sphere about each group's
        # centroid containing all of them (frame (G,), local centre (G, 3), radius (G,)).
        members = np.argsort(self.joint, kind="stable").astype(np.int64)
        start = np.searchsorted(self.joint[members], frames).astype(np.int64)
        start = np.append(start, len(members))
        g_local = np.array([self.centers[members[a:b]].mean(axis=0) for a, b in zip(start[:-1], start[1:])])
        g_radius = np.array([np.max(np.linalg.norm(self.centers[members[a:b]] - g_local[g], axis=1)
                                    + self.radii[members[a:b]]) for g, (a, b) in enumerate(zip(start[:-1], start[1:]))])
        object.__setattr__(self, "groups", (members, start, frames.astype(np.int64), g_local, g_radius))

    def world_centers(self, acc: np.ndarray) -> np.ndarray:
        """acc (B, D, 4, 4) from CompiledChain.joint_transforms -> centres (B, S, 3) m, base frame."""
        b = acc.shape[0]
        if self._frames[0] < 0:
            # the base's spheres do not move: identity frame for them
            ext = np.empty((b, len(self._frames), 3, 4))
            ext[:, 0] = np.eye(4)[:3]
            ext[:, 1:] = acc[:, self._frames[1:], :3]
        else:
            ext = acc[:, self._frames, :3]
        pts = ext[..., :3] @ self._padded + ext[..., 3:]                  # (B, F, 3, per)
        return np.swapaxes(pts, 2, 3).reshape(b, -1, 3)[:, self._slot]


# --- polytopes of the collision elements -----------------------------------------------------------------
def _transform(points: np.ndarray, t: np.ndarray) -> np.ndarray:
    return points @ t[:3, :3].T + t[:3, 3]


def _box_corners(size: np.ndarray) -> np.ndarray:
    h = np.asarray(size, dtype=np.float64) / 2
    return np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h


def _cylinder_prism(radius: float, length: float) -> np.ndarray:
    n = CYLINDER_PRISM_SIDES
    ang = 2 * np.pi * (np.arange(n) + 0.5) / n
    rc = radius / np.cos(np.pi / n)          # circumradius of the polygon whose apothem is the radius
    ring = np.stack([rc * np.cos(ang), rc * np.sin(ang)], axis=1)
    return np.concatenate([np.c_[ring, np.full(n, -length / 2)], np.c_[ring, np.full(n, length / 2)]])


@lru_cache(maxsize=256)
def _mesh_vertices(path: str) -> np.ndarray:
    import trimesh

    try:
        mesh = trimesh.load(path, force="mesh")
    except (ValueError, OSError, KeyError, IndexError) as e:
        raise ArmGeometryError(f"collision mesh {path} cannot be read ({type(e).__name__}: {e}): the arm's "
                               "geometry for obstacle checks is unknown") from None
    v = np.asarray(getattr(mesh, "vertices", np.zeros((0, 3))), dtype=np.float64)
    if v.ndim != 2 or v.shape[0] < 4:
        raise ArmGeometryError(f"collision mesh {path} has no usable vertices")
    return v


def element_points(geom) -> np.ndarray | None:
    """Points (N, 3) whose convex hull contains one collision element, in its link's frame; None for a sphere."""
    if geom.kind == "sphere":
        return None
    if geom.kind == "box":
        local = _box_corners(geom.size)
    elif geom.kind == "cylinder":
        local = _cylinder_prism(geom.radius, geom.length)
    elif geom.kind == "mesh":
        if geom.mesh_path is None:
            raise ArmGeometryError(f"collision mesh {geom.filename} was not found: the arm's geometry for "
                                   "obstacle checks is unknown")
        local = _mesh_vertices(str(geom.mesh_path)) * np.asarray(geom.scale, dtype=np.float64)
    else:
        raise ArmGeometryError(f"collision geometry of kind {geom.kind!r} is not supported")
    return _transform(local, geom.origin)


# --- covering a polytope with spheres ------------------------------------------------------------------
def _interior_point(halfspaces: np.ndarray) -> np.ndarray | None:
    """The Chebyshev centre of {x : A x + b <= 0} (halfspaces (H, 4) = [A | b]), None if empty."""
    a, b = halfspaces[:, :3], halfspaces[:, 3]
    norm = np.linalg.norm(a, axis=1)
    res = linprog(c=[0, 0, 0, -1], A_ub=np.c_[a, norm], b_ub=-b, bounds=[(None, None)] * 3 + [(0, None)],
                  method="highs")
    if not res.success or res.x[3] < 1e-9:
        return None
    return res.x[:3]


def _piece_vertices(hull_eq: np.ndarray, centers: np.ndarray, k: int) -> np.ndarray | None:
    """Vertices of the polytope (hull_eq (H, 4), A x + b <= 0) cut to the Voronoi cell of centers[k]."""
    others = np.delete(centers, k, axis=0)
    ck = centers[k]
    # |x - c_k|^2 <= |x - c_j|^2  <=>  2 (c_j - c_k) . x + |c_k|^2 - |c_j|^2 <= 0
    cuts = np.c_[2 * (others - ck), (ck @ ck) - np.einsum("ij,ij->i", others, others)]
    hs = np.concatenate([hull_eq, cuts]) if len(others) else hull_eq
    inner = _interior_point(hs)
    if inner is None:
        return None
    return HalfspaceIntersection(hs, inner).intersections


def cover_polytope(points: np.ndarray, slab_ratio: float = SLAB_TO_HALF_WIDTH) -> tuple[np.ndarray, np.ndarray]:
    """Spheres whose union contains the convex hull of points (N, 3) -> (centers (n, 3), radii (n,))."""
    hull = ConvexHull(points)
    verts = points[hull.vertices]
    mean = verts.mean(axis=0)
    _, _, axes = np.linalg.svd(verts - mean, full_matrices=False)
    proj = (verts - mean) @ axes.T                      # in the principal frame
    lo, hi = proj.min(axis=0), proj.max(axis=0)
    half_width = max(0.5 * max(hi[1] - lo[1], hi[2] - lo[2]), 1e-6)
    n = int(np.clip(np.ceil((hi[0] - lo[0]) / (slab_ratio * 2 * half_width) * 2), 1, MAX_SPHERES_PER_ELEMENT))
    s = (hi[0] - lo[0]) / n
    mid = 0.5 * (lo + hi)
    local = np.zeros((n, 3))
    local[:, 0] = lo[0] + s * (np.arange(n) + 0.5)
    local[:, 1:] = mid[1:]
    centers = mean + local @ axes
    eq = hull.equations
    radii = np.zeros(n)
    for it in range(CENTER_REFINE_ITERATIONS + 1):
        pieces = [_piece_vertices(eq, centers, k) for k in range(n)]
        keep = [k for k in range(n) if pieces[k] is not None and len(pieces[k])]
        centers, pieces = centers[keep], [pieces[k] for k in keep]
        n = len(centers)
        if it < CENTER_REFINE_ITERATIONS:
            # The middle of each piece's bounding box in the principal frame: a smaller sphere for the same piece.
            centers = np.array([mean + 0.5 * (((pc - mean) @ axes.T).min(0) + ((pc - mean) @ axes.T).max(0)) @ axes
                                for pc in pieces])
    radii = np.array([np.linalg.norm(pc - c, axis=1).max() for pc, c in zip(pieces, centers)])
    return centers, radii + RADIUS_SAFETY_M


def fit_arm_spheres(robot: Robot, slab_ratio: float = SLAB_TO_HALF_WIDTH) -> ArmSpheres:
    """The sphere model of a robot's links (every link below the chain's base, from its URDF)."""
    from atp.robot.urdf import chain_joints, read_urdf

    desc = read_urdf(robot.urdf_path)
    chain = chain_joints(desc, robot.ee_link, robot.base_link)
    joint, centers, radii, links = [], [], [], []
    for pl in link_placements(desc, chain):
        for geom in desc.links[pl.link].collisions:
            pts = element_points(geom)
            if pts is None and len(pl.offsets) == 1:
                c = _transform(geom.origin[:3, 3][None], pl.rest)
                cs, rs = c, np.array([geom.radius + RADIUS_SAFETY_M])
            else:
                if pts is None:     # a sphere on a sliding link: the hull of its bounding cubes over the travel
                    pts = _transform(_box_corners(np.full(3, 2 * geom.radius)), geom.origin)
                allpts = np.concatenate([_transform(pts, off) for off in pl.offsets])
                cs, rs = cover_polytope(allpts, slab_ratio)
            joint += [pl.joint] * len(rs)
            centers.append(cs)
            radii.append(rs)
            links += [pl.link] * len(rs)
    if not radii:
        raise ArmGeometryError(f"{robot.urdf_path}: no link has collision geometry: obstacles cannot be checked")
    return ArmSpheres(joint=np.array(joint, dtype=int), centers=np.concatenate(centers),
                      radii=np.concatenate(radii), links=tuple(links))


_CACHE: dict[tuple, ArmSpheres] = {}
_BY_ROBOT: dict[int, tuple[weakref.ref, ArmSpheres]] = {}       # id(robot) -> (the robot, its spheres)


def arm_spheres(robot: Robot) -> ArmSpheres:
    """fit_arm_spheres, computed once per robot (URDF file, its modification time, tip and base), and
    remembered per Robot object (a Robot is immutable: its kinematics are those of the file as it was
    read), so that a plan does not look at the file."""
    hit = _BY_ROBOT.get(id(robot))
    if hit is not None and hit[0]() is robot:
        return hit[1]
    path = Path(robot.urdf_path)
    key = (str(path), path.stat().st_mtime_ns, robot.ee_link, robot.base_link)
    if key not in _CACHE:
        _CACHE[key] = fit_arm_spheres(robot)
    _BY_ROBOT[id(robot)] = (weakref.ref(robot), _CACHE[key])
    weakref.finalize(robot, _BY_ROBOT.pop, id(robot), None)
    return _CACHE[key]

"""Obstacles: spheres, boxes and cylinders in the robot's base frame, and their analytic signed distances.

One formula covers the three shapes. In an obstacle's own frame (p' = R^T (p - c)), let u be
(|p'x|, |p'y|, |p'z|) for a box or sphere and (hypot(p'x, p'y), 0, |p'z|) for a cylinder (axis z), and
q = u - h with h the half extents (box), 0 (sphere) or (radius, BIG, height / 2) (cylinder). Then

    sd(p) = |max(q, 0)| + min(max_k q_k, 0) - rounding        (rounding: the sphere's radius, else 0)

is the exact signed distance (negative inside), and its gradient is the unit vector from the nearest
surface point (outside) or the normal of the nearest face (inside), mapped back through u and R.

Shapes: O obstacles; points (K, 3) m; pair obstacle indices (K,) int.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from atp.errors import InvalidArgumentError
from atp.urdf import rpy_matrix

SHAPES = ("sphere", "box", "cylinder")
MAX_OBSTACLES = 256                # per plan, request and scenes together
DEFAULT_CLEARANCE_M = 0.01
MAX_CLEARANCE_M = 0.5
MAX_OBSTACLE_SIZE_M = 100.0        # any radius, half extent or height
_UNBOUNDED_M = 1e3                 # the cylinder's unused u-axis: never the nearest face
_FAR_M = 1e6                       # where padding obstacles sit


@dataclass(frozen=True)
class Obstacle:
    """One obstacle, base frame, metres and radians. sphere: radius; box: half_extents (3,), rpy;
    cylinder: radius, height, rpy (axis along z before rpy). `field`: where it came from on the wire
    (`constraints.obstacles.3`), for error messages."""

    shape: str
    center: tuple[float, float, float]
    radius: float | None = None
    half_extents: tuple[float, float, float] | None = None
    height: float | None = None
    rpy: tuple[float, float, float] | None = None
    name: str | None = None
    field: str = "constraints.obstacles"

    def __post_init__(self):
        validate_obstacle(self)

    @property
    def label(self) -> str:
        return f"{self.field}" + (f" ('{self.name}')" if self.name else "")

    def to_dict(self) -> dict:
        d = {"shape": self.shape, "center": list(self.center)}
        for k in ("radius", "height", "name"):
            if getattr(self, k) is not None:
                d[k] = getattr(self, k)
        for k in ("half_extents", "rpy"):
            if getattr(self, k) is not None:
                d[k] = list(getattr(self, k))
        return d


def _finite_vec(value, n: int, what: str, field: str) -> None:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InvalidArgumentError(f"{field}.{what}: expected {n} numbers, got {value!r}", field=f"{field}.{what}") from None
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise InvalidArgumentError(f"{field}.{what}: expected {n} finite numbers, got {value!r}", field=f"{field}.{what}")


def _size(value, what: str, field: str) -> None:
    if value is None:
        raise InvalidArgumentError(f"{field}.{what} is required for this shape", field=f"{field}.{what}")
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise InvalidArgumentError(f"{field}.{what}: expected a number, got {value!r}", field=f"{field}.{what}")
    if not (math.isfinite(value) and 0 < value <= MAX_OBSTACLE_SIZE_M):
        raise InvalidArgumentError(f"{field}.{what}: must be a finite size in (0, {MAX_OBSTACLE_SIZE_M}] m, got {value}",
                                   field=f"{field}.{what}")


def validate_obstacle(o: Obstacle) -> None:
    """Raise InvalidArgumentError naming the field of what is wrong."""
    f = o.field
    if o.shape not in SHAPES:
        raise InvalidArgumentError(f"{f}.shape: unknown shape {o.shape!r}, expected one of {list(SHAPES)}",
                                   field=f"{f}.shape")
    _finite_vec(o.center, 3, "center", f)
    if o.rpy is not None:
        _finite_vec(o.rpy, 3, "rpy", f)
    needs = {"sphere": ("radius",), "box": ("half_extents",), "cylinder": ("radius", "height")}[o.shape]
    for k in ("radius", "half_extents", "height"):
        if k not in needs and getattr(o, k) is not None:
            raise InvalidArgumentError(f"{f}.{k}: a {o.shape} has no {k}", field=f"{f}.{k}")
    if o.shape == "sphere" and o.rpy is not None:
        raise InvalidArgumentError(f"{f}.rpy: a sphere has no orientation", field=f"{f}.rpy")
    if o.shape == "box":
        _finite_vec(o.half_extents, 3, "half_extents", f)
        for i, v in enumerate(o.half_extents):
            _size(v, f"half_extents.{i}", f)
    else:
        _size(o.radius, "radius", f)
        if o.shape == "cylinder":
            _size(o.height, "height", f)


def obstacle_from_dict(d: dict, field: str) -> Obstacle:
    """An obstacle from its wire form {"shape", "center", "radius"?, "half_extents"?, "height"?, "rpy"?,
    "name"?} (validated again here). Raises InvalidArgumentError naming field."""
    known = {"shape", "center", "radius", "half_extents", "height", "rpy", "name"}
    if not isinstance(d, dict):
        raise InvalidArgumentError(f"{field}: an obstacle is an object, got {type(d).__name__}", field=field)
    unknown = sorted(set(d) - known)
    if unknown:
        raise InvalidArgumentError(f"{field}: unknown fields {unknown}", field=f"{field}.{unknown[0]}")
    tup = {k: tuple(d[k]) if isinstance(d.get(k), (list, tuple)) else d.get(k)
           for k in ("center", "half_extents", "rpy")}
    return Obstacle(shape=d.get("shape"), center=tup["center"], radius=d.get("radius"),
                    half_extents=tup["half_extents"], height=d.get("height"), rpy=tup["rpy"], name=d.get("name"),
                    field=field)


def check_count(count: int, field: str = "constraints.obstacles") -> None:
    if count > MAX_OBSTACLES:
        raise InvalidArgumentError(f"{count} obstacles (scenes and request together): at most {MAX_OBSTACLES}",
                                   field=field)


@dataclass(frozen=True)
class PackedObstacles:
    """O obstacles as arrays: center (O, 3), rot (O, 3, 3) (columns: the obstacle's axes in the base
    frame), half (O, 3) the h of the module's formula, rounding (O,), cylinder (O,) bool, bound (O,) m
    (radius of a sphere about the centre containing the obstacle)."""

    center: np.ndarray
    rot: np.ndarray
    half: np.ndarray
    rounding: np.ndarray
    cylinder: np.ndarray
    bound: np.ndarray

    @property
    def count(self) -> int:
        return len(self.bound)


def pack(obstacles, pad_to: int | None = None) -> PackedObstacles:
    """Obstacles -> PackedObstacles, padded to `pad_to` with points far away (they never come near)."""
    obstacles = list(obstacles)
    n = max(len(obstacles), pad_to or 0)
    center = np.full((n, 3), _FAR_M)
    rot = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
    half = np.zeros((n, 3))
    rounding = np.zeros(n)
    cylinder = np.zeros(n, dtype=bool)
    bound = np.zeros(n)
    for i, o in enumerate(obstacles):
        center[i] = o.center
        if o.rpy is not None:
            rot[i] = rpy_matrix(np.asarray(o.rpy, dtype=np.float64))
        if o.shape == "sphere":
            rounding[i] = bound[i] = o.radius
        elif o.shape == "box":
            half[i] = o.half_extents
            bound[i] = float(np.linalg.norm(o.half_extents))
        else:
            half[i] = (o.radius, _UNBOUNDED_M, o.height / 2)
            cylinder[i] = True
            bound[i] = math.hypot(o.radius, o.height / 2)
    return PackedObstacles(center, rot, half, rounding, cylinder, bound)


def signed_distance(obs: PackedObstacles, points: np.ndarray, index: np.ndarray,
                    with_gradient: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
    """Signed distance of points (K, 3) m to obstacles index (K,) -> (sd (K,) m, gradient (K, 3) unit or None)."""
    rot = obs.rot[index]
    local = np.einsum("kji,kj->ki", rot, points - obs.center[index])       # R^T (p - c)
    cyl = obs.cylinder[index]
    rho = np.hypot(local[:, 0], local[:, 1])
    u = np.abs(local)
    u[cyl, 0] = rho[cyl]
    u[cyl, 1] = 0.0
    q = u - obs.half[index]
    pos = np.maximum(q, 0.0)
    out_len = np.sqrt(np.einsum("ki,ki->k", pos, pos))
    qmax = q.max(axis=1)
    sd = out_len + np.minimum(qmax, 0.0) - obs.rounding[index]
    if not with_gradient:
        return sd, None
    outside = out_len > 0
    g_u = np.zeros_like(q)
    g_u[outside] = pos[outside] / out_len[outside, None]
    inside = ~outside
    g_u[inside, np.argmax(q[inside], axis=1)] = 1.0
    sign = np.where(local >= 0, 1.0, -1.0)
    g_local = g_u * sign
    # A cylinder's radial component points along (p'x, p'y) / rho (any horizontal direction on its axis).
    safe = np.where(rho > 1e-12, rho, 1.0)
    radial = np.where(rho[:, None] > 1e-12, local[:, :2] / safe[:, None], np.array([1.0, 0.0]))
    g_local[cyl, 0] = g_u[cyl, 0] * radial[cyl, 0]
    g_local[cyl, 1] = g_u[cyl, 0] * radial[cyl, 1]
    grad = np.einsum("kij,kj->ki", rot, g_local)
    return sd, grad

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
from atp.robot.urdf import rpy_rows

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

    def __post_init__(self):
        # One row per obstacle for signed_distance's single gather: center (3), rot row-major (9),
        # half (3), rounding, cylinder (1.0 / 0.0).
        if "table" not in self.__dict__:
            table = np.concatenate([self.center, self.rot.reshape(-1, 9), self.half, self.rounding[:, None],
                                    self.cylinder[:, None].astype(np.float64)], axis=1)
            object.__setattr__(self, "table", table)

    @classmethod
    def from_table(cls, table: np.ndarray, bound: np.ndarray) -> "PackedObstacles":
        """The obstacles of a table (O, 17) (the layout above) and their bounds (O,); the fields are views
        of the table."""
        out = cls.__new__(cls)
        object.__setattr__(out, "table", table)
        for name, value in (("center", table[:, 0:3]), ("rot", table[:, 3:12].reshape(-1, 3, 3)),
                            ("half", table[:, 12:15]), ("rounding", table[:, 15]), ("cylinder", table[:, 16] > 0.5),
                            ("bound", bound)):
            object.__setattr__(out, name, value)
        return out


_IDENTITY_ROWS = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
_PAD_ROW = (_FAR_M, _FAR_M, _FAR_M) + _IDENTITY_ROWS + (0.0, 0.0, 0.0, 0.0, 0.0)


def pack(obstacles, pad_to: int | None = None) -> PackedObstacles:
    """Obstacles -> PackedObstacles, padded to `pad_to` with points far away (they never come near). One
    row of the table per obstacle, built in Python and converted once (a request's obstacles are few)."""
    rows = []
    bounds = []
    for o in obstacles:
        rot = _IDENTITY_ROWS if o.rpy is None else rpy_rows(o.rpy)
        if o.shape == "sphere":
            shape = (0.0, 0.0, 0.0, float(o.radius), 0.0)
            bounds.append(float(o.radius))
        elif o.shape == "box":
            hx, hy, hz = (float(v) for v in o.half_extents)
            shape = (hx, hy, hz, 0.0, 0.0)
            bounds.append(math.hypot(hx, hy, hz))
        else:
            shape = (float(o.radius), _UNBOUNDED_M, o.height / 2, 0.0, 1.0)
            bounds.append(math.hypot(o.radius, o.height / 2))
        rows.append(tuple(float(v) for v in o.center) + rot + shape)
    pad = max(0, (pad_to or 0) - len(rows))
    table = np.array(rows + [_PAD_ROW] * pad, dtype=np.float64).reshape(-1, 17)
    return PackedObstacles.from_table(table, np.array(bounds + [0.0] * pad, dtype=np.float64))


def signed_distance(obs: PackedObstacles, points: np.ndarray, index: np.ndarray,
                    with_gradient: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
    """Signed distance of points (K, 3) m to obstacles index (K,) -> (sd (K,) m, gradient (K, 3) unit or None).

    Written per coordinate on one gather of the obstacles' parameters (`PackedObstacles.table`): with
    K in the thousands, numpy's per-call overhead on (K, 3, 3) gathers and masked assignments was most
    of the time."""
    t = obs.table[index]                                                   # (K, 17)
    dx, dy, dz = points[:, 0] - t[:, 0], points[:, 1] - t[:, 1], points[:, 2] - t[:, 2]
    # R^T (p - c): R's columns are the obstacle's axes, stored row-major in t[:, 3:12]
    lx = t[:, 3] * dx + t[:, 6] * dy + t[:, 9] * dz
    ly = t[:, 4] * dx + t[:, 7] * dy + t[:, 10] * dz
    lz = t[:, 5] * dx + t[:, 8] * dy + t[:, 11] * dz
    cyl = t[:, 16] > 0.5
    rho = np.sqrt(lx * lx + ly * ly)
    ux = np.where(cyl, rho, np.abs(lx))
    uy = np.where(cyl, 0.0, np.abs(ly))
    uz = np.abs(lz)
    qx, qy, qz = ux - t[:, 12], uy - t[:, 13], uz - t[:, 14]
    px, py, pz = np.maximum(qx, 0.0), np.maximum(qy, 0.0), np.maximum(qz, 0.0)
    out_len = np.sqrt(px * px + py * py + pz * pz)
    qmax = np.maximum(np.maximum(qx, qy), qz)
    sd = out_len + np.minimum(qmax, 0.0) - t[:, 15]
    if not with_gradient:
        return sd, None
    outside = out_len > 0
    inv = 1.0 / np.where(outside, out_len, 1.0)
    # inside: the normal of the nearest face (the largest q; ties to the first axis)
    in_x = (qx >= qy) & (qx >= qz)
    in_y = ~in_x & (qy >= qz)
    in_z = ~in_x & ~in_y
    gx = np.where(outside, px * inv, in_x)
    gy = np.where(outside, py * inv, in_y)
    gz = np.where(outside, pz * inv, in_z)
    sx = np.where(lx >= 0, 1.0, -1.0)
    sy = np.where(ly >= 0, 1.0, -1.0)
    sz = np.where(lz >= 0, 1.0, -1.0)
    # a cylinder's radial component points along (p'x, p'y) / rho (any horizontal direction on its axis)
    on_axis = rho <= 1e-12
    safe = np.where(on_axis, 1.0, rho)
    rx = np.where(on_axis, 1.0, lx / safe)
    ry = np.where(on_axis, 0.0, ly / safe)
    glx = np.where(cyl, gx * rx, gx * sx)
    gly = np.where(cyl, gx * ry, gy * sy)
    glz = gz * sz
    grad = np.empty((len(sd), 3))
    grad[:, 0] = t[:, 3] * glx + t[:, 4] * gly + t[:, 5] * glz
    grad[:, 1] = t[:, 6] * glx + t[:, 7] * gly + t[:, 8] * glz
    grad[:, 2] = t[:, 9] * glx + t[:, 10] * gly + t[:, 11] * glz
    return sd, grad

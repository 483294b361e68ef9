"""Obstacles drawn in the page's 3-D scene, in the wire's format (docs/wire.md, "Obstacles and scenes"):
[{"shape": "sphere" | "box" | "cylinder", "center": [3], "radius"?, "half_extents"?, "height"?, "rpy"?,
"name"?}] (base frame, m, rad). The page draws those of the scenes its shown plan was checked against,
read from the service's `atp/scenes`.
"""

from __future__ import annotations

import math

import numpy as np

from atp_ui.config import COLOR_OBSTACLE

OBSTACLE_OPACITY = 0.45


def rpy_to_wxyz(rpy) -> tuple[float, float, float, float]:
    """URDF roll-pitch-yaw (rad, fixed axes x, y, z: R = Rz(yaw) Ry(pitch) Rx(roll)) -> quaternion wxyz."""
    r, p, y = (float(v) for v in rpy)
    cr, sr, cp, sp, cy, sy = (math.cos(r / 2), math.sin(r / 2), math.cos(p / 2), math.sin(p / 2),
                              math.cos(y / 2), math.sin(y / 2))
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


def draw_obstacles(scene, obstacles: list[dict], root: str = "/obstacles") -> list:
    """Add one scene node per obstacle under root (the caller removes the old ones). Returns the handles.
    Raises ValueError naming the obstacle and field when one is malformed."""
    handles = []
    for i, ob in enumerate(obstacles):
        shape = ob.get("shape")
        center = np.asarray(ob.get("center", ()), dtype=np.float64)
        if center.shape != (3,):
            raise ValueError(f"obstacles.{i}.center: expected 3 numbers, got {ob.get('center')!r}")
        wxyz = rpy_to_wxyz(ob.get("rpy", (0.0, 0.0, 0.0)))
        name = f"{root}/{i}"
        if shape == "sphere":
            h = scene.add_icosphere(name, radius=float(ob["radius"]), color=COLOR_OBSTACLE,
                                    opacity=OBSTACLE_OPACITY, position=center)
        elif shape == "box":
            dims = 2.0 * np.asarray(ob["half_extents"], dtype=np.float64)
            h = scene.add_box(name, color=COLOR_OBSTACLE, dimensions=dims, opacity=OBSTACLE_OPACITY,
                              position=center, wxyz=wxyz)
        elif shape == "cylinder":
            h = scene.add_cylinder(name, radius=float(ob["radius"]), height=float(ob["height"]),
                                   color=COLOR_OBSTACLE, opacity=OBSTACLE_OPACITY, position=center, wxyz=wxyz)
        else:
            raise ValueError(f"obstacles.{i}.shape: expected sphere, box or cylinder, got {shape!r}")
        handles.append(h)
    return handles

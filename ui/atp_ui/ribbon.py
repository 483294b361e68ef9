"""The plan's hand path as one skinned mesh: a band of three orthogonal ribbons along the path, each
waypoint a bone. A new plan of the same length moves the bones (one position per waypoint); viser's
browser client applies bone and node poses in the animation frame that applies the messages, whereas new
line points go through a React commit and are drawn one frame later. With software WebGL a frame is tens
of milliseconds, so the path is drawn with the arm, in the same frame (bench/bench_ui.py checks which
messages a plan sends).

Shapes: points (T, 3) metres; vertices (6 T, 3): per waypoint k, 6 k + 2 a + s is p_k + (2 s - 1) r e_a for
axis a in (x, y, z) and side s in (0, 1); faces (3 (T - 1) 2, 3); skin weights (6 T, T), one bone each.
"""

from __future__ import annotations

import numpy as np
import viser


def ribbon_mesh(points, half_width_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """points (T, 3), T >= 2 -> vertices (6 T, 3) float32, faces (6 (T - 1), 3) uint32, weights (6 T, T):
    three ribbons (offset along x, y and z) joining consecutive waypoints; at least two of them have area
    whatever the path's direction."""
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] < 2:
        raise ValueError(f"points: expected shape (T >= 2, 3), got {p.shape}")
    t = p.shape[0]
    offsets = np.concatenate([np.stack([-e, e]) for e in np.eye(3)]) * half_width_m      # (6, 3)
    vertices = (p[:, None, :] + offsets[None]).reshape(6 * t, 3)
    k = np.arange(t - 1)[:, None]
    a = np.arange(3)[None, :]
    v0, v1 = 6 * k + 2 * a, 6 * k + 2 * a + 1                  # (T-1, 3): this waypoint's two sides
    w0, w1 = v0 + 6, v1 + 6                                    # the next waypoint's
    faces = np.stack([np.stack([v0, v1, w1], -1), np.stack([v0, w1, w0], -1)], axis=2).reshape(-1, 3)
    weights = np.repeat(np.eye(t), 6, axis=0)
    return vertices.astype(np.float32), faces.astype(np.uint32), weights


class HandPathRibbon:
    """The shown plan's hand path under scene node `name`. set(points) moves its bones, or builds the mesh
    when the number of waypoints changes (the first plan, another model)."""

    def __init__(self, scene: viser.SceneApi, name: str, color, half_width_m: float, material: str = "toon3"):
        self._scene, self.name, self.color = scene, name, tuple(color)
        self.half_width_m, self.material = half_width_m, material
        self.mesh = None
        self.waypoints = 0

    def set(self, points) -> None:
        p = np.asarray(points, dtype=np.float64)
        if self.mesh is None or p.shape[0] != self.waypoints:
            self.remove()
            vertices, faces, weights = ribbon_mesh(p, self.half_width_m)
            # The bind pose is the first path: a vertex follows its bone by the bone's displacement.
            self.mesh = self._scene.add_mesh_skinned(
                self.name, vertices, faces, bone_wxyzs=np.tile([1.0, 0.0, 0.0, 0.0], (p.shape[0], 1)),
                bone_positions=p, skin_weights=weights, color=self.color, material=self.material, side="double",
                cast_shadow=False, receive_shadow=False)
            self.bind = p.copy()
            self.waypoints = p.shape[0]
            return
        for bone, q in zip(self.mesh.bones, p):
            bone.position = q

    def positions(self) -> np.ndarray:
        """Where the drawn waypoints are (T, 3): the bones' positions as sent to the browser."""
        if self.mesh is None:
            return np.zeros((0, 3))
        return np.array([np.asarray(b.position) for b in self.mesh.bones])

    def remove(self) -> None:
        if self.mesh is not None:
            self.mesh.remove()
        self.mesh, self.waypoints = None, 0


def add_band(scene: viser.SceneApi, name: str, points, color, half_width_m: float, material: str = "toon3"):
    """A fixed path (T, 3) as a static band (a mesh, no bones): the ghost paths. A mesh costs software
    WebGL less than a line node of the same path (bench/bench_ui_frame.py)."""
    vertices, faces, _ = ribbon_mesh(points, half_width_m)
    return scene.add_mesh_simple(name, vertices, faces, color=tuple(color), material=material, side="double",
                                 cast_shadow=False, receive_shadow=False)

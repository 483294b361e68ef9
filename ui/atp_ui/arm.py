"""The arm on the page: the URDF's visual geometry as viser meshes under one frame per link, posed from a
plan's joints with atp_ui.kinematics.local_transforms (no scene-graph update per pose).

Chosen for a browser without a GPU (software WebGL renders every pixel on the CPU): each visual is one
mesh in one colour with viser's toon material (lit by the default lights; no image-based lighting, no
shadows), and a visual with more than DISPLAY_MAX_FACES triangles is drawn from a simplified copy (quadric
decimation, fast-simplification through trimesh). The hand path and the planner use the URDF itself,
never these display copies.

Shapes: q (D,) radians in the plan's joint order; vertices (V, 3) metres in their link's frame.
"""

from __future__ import annotations

import logging

import numpy as np
import trimesh
import viser
import viser.transforms as vtf

from atp_ui import config as C
from atp_ui.kinematics import joint_motions, local_transforms

log = logging.getLogger("atp_ui.arm")


def display_mesh(mesh: trimesh.Trimesh, max_faces: int = C.DISPLAY_MAX_FACES) -> trimesh.Trimesh:
    """mesh, or a quadric-decimated copy of at most max_faces triangles when it has more."""
    if len(mesh.faces) <= max_faces:
        return mesh
    simple = mesh.simplify_quadric_decimation(face_count=max_faces)
    if len(simple.faces) == 0 or len(simple.faces) > max_faces:
        raise ValueError(f"decimating a {len(mesh.faces)}-triangle mesh to {max_faces} gave {len(simple.faces)}")
    return simple


def display_color(mesh: trimesh.Trimesh) -> tuple[int, int, int]:
    """One RGB colour (0-255) for a visual: its material's or colour visual's main colour."""
    visual = mesh.visual
    color = None
    material = getattr(visual, "material", None)
    if material is not None:
        color = getattr(material, "main_color", None)
    elif getattr(visual, "kind", None) in ("face", "vertex"):
        color = visual.main_color
    if color is None:
        return C.COLOR_ARM_DEFAULT
    return tuple(int(c) for c in np.asarray(color)[:3])


class ArmDrawing:
    """The URDF's links as frames under `root` (one per joint's child link, nested as the URDF's tree) with
    their visual meshes; pose(q) sets every joint's transform. urdf: a yourdfpy.URDF with its visual scene
    loaded; joint_names (D,): the order of q."""

    def __init__(self, scene: viser.SceneApi, urdf, joint_names, root: str = "/robot"):
        self.motions = joint_motions(urdf, joint_names)
        self.dof = len(tuple(joint_names))
        base = urdf.base_link
        path = {base: f"{root}/{base}"}
        by_child = {m.child: m for m in self.motions}

        def link_path(link: str) -> str:
            if link not in path:
                path[link] = f"{link_path(by_child[link].parent)}/{link}"
            return path[link]

        self.root = scene.add_frame(root, show_axes=False)
        self.base = scene.add_frame(path[base], show_axes=False)
        self.frames = [scene.add_frame(link_path(m.child), show_axes=False) for m in self.motions]
        self.meshes = []
        self.faces_shown: dict[str, int] = {}
        graph = urdf.scene.graph
        for name, mesh in urdf.scene.geometry.items():
            link = graph.transforms.parents[name]
            t_link_geom = graph.get(frame_to=name, frame_from=link)[0]
            shown = display_mesh(mesh).copy()
            shown.apply_transform(t_link_geom)
            self.faces_shown[name] = len(shown.faces)
            self.meshes.append(scene.add_mesh_simple(
                f"{link_path(link)}/{name}", np.asarray(shown.vertices, np.float32),
                np.asarray(shown.faces, np.uint32), color=display_color(mesh), material=C.ARM_MATERIAL,
                cast_shadow=False, receive_shadow=False))
        self._scene = scene
        self.pose(np.zeros(self.dof), full=True)

    def pose(self, q, full: bool = False) -> None:
        """Draw the arm at q (D,) rad: a revolute joint's frame turns (its position is its origin's), a
        prismatic one's moves, a fixed one's stays (full: set every frame's whole pose). viser sends only
        the values that changed."""
        q = np.asarray(q, dtype=np.float64)
        if q.shape != (self.dof,):
            raise ValueError(f"q: expected shape ({self.dof},), got {q.shape}")
        local = local_transforms(self.motions, q)
        wxyz = vtf.SO3.from_matrix(local[:, :3, :3]).wxyz          # (J, 4), one batched conversion
        for m, frame, quat, t in zip(self.motions, self.frames, wxyz, local):
            if full or m.kind == "revolute":
                frame.wxyz = quat
            if full or m.kind == "prismatic":
                frame.position = t[:3, 3]

    def remove(self) -> None:
        """Remove the meshes, then the frames (deepest first), then the root."""
        for h in [*self.meshes, *sorted(self.frames, key=lambda f: -f.name.count("/")), self.base, self.root]:
            h.remove()
        self.meshes, self.frames = [], []

"""The page's arm drawing (atp_ui.arm): per-joint transforms against yourdfpy's scene graph, high-poly
visuals drawn from decimated copies that keep their shape, and the drawn links where forward kinematics
puts them, on a real viser server (the frames' poses as the server sends them)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
import viser
import viser.transforms as vtf
import yourdfpy

from atp_client.zconfig import free_loopback_port
from atp_ui import config as C
from atp_ui.arm import ArmDrawing, display_color, display_mesh
from atp_ui.kinematics import box_edges, joint_motions, local_transforms

POSE_TOLERANCE = 1e-9              # composed link transforms vs yourdfpy's (metres and rotation entries)
SHAPE_TOLERANCE_M = 2e-3           # a decimated sphere's vertices stay this close to its surface
SPHERE_RADIUS_M = 0.05


def _load(path) -> yourdfpy.URDF:
    return yourdfpy.URDF.load(str(path), build_scene_graph=True, load_meshes=True,
                              build_collision_scene_graph=False, load_collision_meshes=False)


def _world(motions, local) -> dict[str, np.ndarray]:
    parents = {m.child: m.parent for m in motions}
    by_child = {m.child: t for m, t in zip(motions, local)}
    out: dict[str, np.ndarray] = {}

    def world(link):
        if link not in out:
            out[link] = world(parents[link]) @ by_child[link] if link in parents else np.eye(4)
        return out[link]

    for m in motions:
        world(m.child)
    return out


def _drawn(arm: ArmDrawing) -> list[np.ndarray]:
    """Each frame's transform as the server holds it (what it sent the browser)."""
    out = []
    for f in arm.frames:
        t = np.eye(4)
        t[:3, :3] = vtf.SO3(np.asarray(f.wxyz)).as_matrix()
        t[:3, 3] = f.position
        out.append(t)
    return out


@pytest.fixture
def server():
    s = viser.ViserServer(host="127.0.0.1", port=free_loopback_port(), verbose=False)
    yield s
    s.stop()


def _urdfs():
    from atp.robot.kinematics import get_robot
    from atp_sim.tasks import EXAMPLE_ARMS

    out = [(get_robot(n).urdf_path, get_robot(n).joint_names) for n in ("lwr4", "iiwa")]
    xarm = EXAMPLE_ARMS["xarm6"].urdf_path()
    out.append((xarm, tuple(yourdfpy.URDF.load(str(xarm), load_meshes=False).actuated_joint_names)))
    return out


@pytest.mark.parametrize("case", range(3), ids=["lwr4", "iiwa", "xarm6"])
def test_local_transforms_compose_to_yourdfpys_link_poses(case, rng):
    path, names = _urdfs()[case]
    urdf = _load(path)
    motions = joint_motions(urdf, names)
    for _ in range(5):
        q = rng.uniform(-1.5, 1.5, len(names))
        urdf.update_cfg(dict(zip(names, q)))
        world = _world(motions, local_transforms(motions, q))
        for link, t in world.items():
            np.testing.assert_allclose(t, urdf.get_transform(link, urdf.base_link), atol=POSE_TOLERANCE)
    with pytest.raises(ValueError, match=r"q: expected shape \(D,\)"):
        local_transforms(motions, np.zeros((2, len(names))))


def _sphere_urdf(tmp_path, subdivisions: int = 5) -> tuple:
    sphere = trimesh.creation.icosphere(subdivisions=subdivisions, radius=SPHERE_RADIUS_M)
    sphere.export(tmp_path / "ball.stl")
    (tmp_path / "arm.urdf").write_text(f"""<robot name="ballarm">
  <link name="base"/>
  <link name="upper"><visual><origin xyz="0 0 0.1"/><geometry><mesh filename="ball.stl"/></geometry>
    <material name="m"><color rgba="0.2 0.4 0.8 1"/></material></visual></link>
  <link name="tip"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="upper"/><origin xyz="0 0 0.3" rpy="0 0.2 0"/>
    <axis xyz="0 0 1"/><limit lower="-3" upper="3" velocity="1" effort="1"/></joint>
  <joint name="j2" type="prismatic"><parent link="upper"/><child link="tip"/><origin xyz="0.2 0 0"/>
    <axis xyz="1 0 0"/><limit lower="0" upper="0.1" velocity="1" effort="1"/></joint>
</robot>""")
    return tmp_path / "arm.urdf", len(sphere.faces)


def test_a_high_poly_visual_is_drawn_decimated_but_keeps_its_shape_and_place(tmp_path, server):
    path, faces = _sphere_urdf(tmp_path)
    assert faces > C.DISPLAY_MAX_FACES
    urdf = _load(path)
    arm = ArmDrawing(server.scene, urdf, ("j1", "j2"))
    (shown,) = arm.faces_shown.values()
    assert 0 < shown <= C.DISPLAY_MAX_FACES
    (mesh,) = arm.meshes
    assert mesh.name.startswith("/robot/base/upper/")                 # under its link's frame
    radius = np.linalg.norm(np.asarray(mesh.vertices) - [0.0, 0.0, 0.1], axis=1)    # the visual's origin
    assert np.abs(radius - SPHERE_RADIUS_M).max() < SHAPE_TOLERANCE_M
    assert tuple(mesh.color) == (51, 102, 204) and mesh.material == C.ARM_MATERIAL
    q = np.array([0.7, 0.05])
    arm.pose(q)
    urdf.update_cfg(q)
    world = _world(arm.motions, _drawn(arm))
    for link in ("upper", "tip"):
        np.testing.assert_allclose(world[link], urdf.get_transform(link, "base"), atol=1e-6)
    with pytest.raises(ValueError, match=r"q: expected shape \(2,\)"):
        arm.pose(np.zeros(3))
    arm.remove()
    assert arm.meshes == [] and arm.frames == []


def test_small_meshes_are_drawn_as_they_are_and_colours_come_from_the_visual():
    box = trimesh.creation.box((0.1, 0.2, 0.3))
    assert display_mesh(box) is box
    box.visual.face_colors = (10, 20, 30, 255)
    assert display_color(box) == (10, 20, 30)


def test_box_edges_are_the_twelve_edges():
    box = np.array([[-0.1, 0.2], [0.0, 0.5], [1.0, 1.25]])
    e = box_edges(box)
    assert e.shape == (12, 2, 3)
    lengths = np.sort(np.linalg.norm(e[:, 1] - e[:, 0], axis=1))
    np.testing.assert_allclose(lengths, np.repeat([0.25, 0.3, 0.5], 4), atol=1e-6)
    assert np.all((e >= box[:, 0] - 1e-6) & (e <= box[:, 1] + 1e-6))


def test_the_band_of_a_path_follows_its_bones(server):
    from atp_ui.ribbon import HandPathRibbon, ribbon_mesh

    pts = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.1, 0.2, 0.0], [0.1, 0.2, 0.3]])
    v, f, w = ribbon_mesh(pts, 0.003)
    assert v.shape == (24, 3) and f.shape == (18, 3) and w.shape == (24, 4)
    np.testing.assert_allclose(v.reshape(4, 6, 3).mean(axis=1), pts, atol=1e-7)     # centred on the path
    assert np.all(w.sum(axis=1) == 1) and np.all(np.argmax(w, axis=1) == np.repeat(np.arange(4), 6))
    tri = v[f]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).reshape(3, 3, 2)
    assert np.all((area.sum(axis=2) > 1e-6).sum(axis=1) == 2)     # each segment: two of three ribbons have area
    with pytest.raises(ValueError, match="points"):
        ribbon_mesh(pts[:1], 0.003)
    band = HandPathRibbon(server.scene, "/plan/path", (0, 0, 255), 0.003)
    band.set(pts)
    first = band.mesh
    band.set(pts + 0.05)                                           # same length: the bones move
    assert band.mesh is first
    np.testing.assert_allclose(band.positions(), pts + 0.05)
    band.set(np.vstack([pts, pts[-1:] + 0.1]))                     # another length: a new band
    assert band.mesh is not first and band.waypoints == 5
    band.remove()
    assert band.positions().shape == (0, 3)


def test_the_floor_grid_lines():
    from atp_ui.kinematics import grid_segments

    g, section = grid_segments(1.0, 0.1, 0.5)
    assert g.shape == (42, 2, 3) and section.shape == (42,)
    np.testing.assert_allclose(np.linalg.norm(g[:, 1] - g[:, 0], axis=1), 2.0, atol=1e-6)    # edge to edge
    assert np.all(g[..., 2] == 0)
    offsets = np.concatenate([g[:21, 0, 1], g[21:, 0, 0]])         # y of the x lines, x of the y lines
    np.testing.assert_allclose(np.sort(offsets[section]), np.repeat([-1.0, -0.5, 0.0, 0.5, 1.0], 2), atol=1e-6)

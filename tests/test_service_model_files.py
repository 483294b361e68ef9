"""`<prefix>/model` and `<prefix>/model/file`: what a page on another machine needs to draw a model
version. Path safety on the pure functions (a URDF with meshes copied into a version folder, as
models built from a URDF carry it; a package:// URDF; a symlink out of the folder), then a real service
answering a bare zenoh client."""

from __future__ import annotations

import hashlib
import json
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import msgpack
import numpy as np
import pytest
import zenoh

from atp.errors import InvalidArgumentError
from atp.learn.pipeline import build_model
from atp.store import write_model
from atp_client.wire import ModelDetailReply
from atp_service import assets
from test_service_support import running_service, zenoh_config, copy_model_version

ROOT = Path(__file__).resolve().parents[1]


def _pybullet_data() -> Path:
    import pybullet_data
    return Path(pybullet_data.getDataPath())


@dataclass
class _Robot:
    urdf_path: Path
    name: str = "r"
    ee_link: str = "tip"
    joint_names: tuple = ()


@dataclass
class _Loaded:
    """The two fields robot_folder reads of a LoadedModel: the version folder and the robot's URDF."""

    path: Path
    robot: _Robot
    manifest: dict = field(default_factory=dict)


def test_a_urdf_copied_into_the_version_folder_serves_its_meshes_and_nothing_else(tmp_path):
    version = tmp_path / "m" / "v1"
    shutil.copytree(_pybullet_data() / "kuka_iiwa", version / "robot")
    (version / "secret.txt").write_text("not a robot file")
    (tmp_path / "outside.obj").write_text("outside the version folder")
    (version / "robot" / "meshes" / "escape.obj").symlink_to(tmp_path / "outside.obj")
    urdf = version / "robot" / "model.urdf"
    urdf.write_text(urdf.read_text().replace("meshes/link_7.obj", "meshes/escape.obj", 1)
                    .replace("meshes/link_6.obj", "../../../../etc/passwd", 1))
    folder = assets.robot_folder(_Loaded(version, _Robot(urdf)))
    assert folder.root == version and folder.urdf == "robot/model.urdf"
    assert "robot/meshes/link_0.obj" in folder.files and "robot/meshes/link_0.stl" in folder.files
    assert "meshes/escape.obj" in folder.missing                 # a symlink out of the version folder
    assert "../../../../etc/passwd" in folder.missing
    assert not any("outside" in p or "secret" in p or "passwd" in p for p in folder.files)
    data = assets.robot_file_bytes(folder, "robot/meshes/link_0.obj")
    assert data == (version / "robot" / "meshes" / "link_0.obj").read_bytes()
    for bad in ("manifest.json", "secret.txt", "robot/../secret.txt", "robot/meshes/escape.obj", "/etc/passwd", "../v1/robot/model.urdf", "robot/meshes"):
        with pytest.raises(InvalidArgumentError, match="is not one of this model's robot files"):
            assets.robot_file_bytes(folder, bad)


def test_package_uris_resolve_relative_to_the_urdf(tmp_path):
    version = tmp_path / "m" / "v1"
    shutil.copytree(_pybullet_data() / "franka_panda", version / "robot")
    folder = assets.robot_folder(_Loaded(version, _Robot(version / "robot" / "panda.urdf")))
    assert folder.missing == ()
    assert folder.mesh_files["package://meshes/collision/hand.obj"] == "robot/meshes/collision/hand.obj"


def test_a_built_in_robot_serves_its_urdf_only():
    from atp.robot.kinematics import get_robot

    robot = get_robot("lwr4")
    folder = assets.robot_folder(_Loaded(ROOT / "model_store" / "lwr4-grasp" / "v1", robot))
    assert list(folder.files) == ["lwr4.urdf"] and folder.missing == ()


@pytest.fixture(scope="module")
def store(tmp_path_factory, iiwa):
    """The bundled model, plus an untrained iiwa model (a robot with meshes) and a copy of the bundled
    model whose demonstrations file cannot be found."""
    root = tmp_path_factory.mktemp("store")
    shutil.copytree(ROOT / "model_store" / "lwr4-grasp", root / "lwr4-grasp")
    shutil.copytree(ROOT / "model_store" / "demos", root / "demos")
    model = build_model(iiwa, 50, np.array([[0, -0.7, 0.2], [0.1, -0.6, 0.3]]), seed=0)
    write_model(root, "iiwa-untrained", model, iiwa, {})
    folder = copy_model_version(root, 1, name="lost-demos")
    m = json.loads((folder / "manifest.json").read_text())
    m["name"] = "lost-demos"
    m["demonstrations"]["files"] = ["nowhere/demos.npz"]
    (folder / "manifest.json").write_text(json.dumps(m))
    return root


@pytest.fixture(scope="module")
def service(tmp_path_factory, store):
    with running_service(tmp_path_factory.mktemp("svc"), store=store, instance_id="files") as svc:
        yield svc


@pytest.fixture(scope="module")
def session(service):
    with zenoh.open(zenoh_config(connect=[service.endpoint])) as s:
        yield s


def _get(session, selector, payload=None):
    replies = list(session.get(selector, payload=payload, timeout=10.0))
    assert len(replies) == 1
    r = replies[0]
    return ("ok", r.ok.payload.to_bytes(), str(r.ok.encoding)) if r.ok is not None else \
        ("err", r.err.payload.to_bytes(), str(r.err.encoding))


def test_model_detail_by_selector(session, lwr4):
    kind, data, enc = _get(session, "atp/model?model=lwr4-grasp;version=1")
    assert kind == "ok" and enc == "application/json"
    d = json.loads(data)
    ModelDetailReply.model_validate(d)
    assert d["model"] == {"name": "lwr4-grasp", "version": 1}
    assert d["manifest"]["demo_codes"] == [1, 1, 0, 0]
    assert d["robot"]["urdf"] == "lwr4.urdf" and d["robot"]["ee_link"] == "lwr4_flange"
    demos = d["demonstrations"]
    assert [x["label"] for x in demos] == d["manifest"]["demonstrations"]["labels"]
    assert [x["c"] for x in demos] == [1, 1, 0, 0]
    for x in demos:
        q = np.asarray(x["positions"])
        assert q.shape == (50, 7)
        np.testing.assert_allclose(x["ee_positions_m"], lwr4.fk(q), atol=1e-12)
        assert np.linalg.norm(np.asarray(x["ee_positions_m"][-1]) - [0, -0.7, 0.2]) < 1e-3


def test_model_detail_default_model_msgpack(session):
    kind, data, enc = _get(session, "atp/model", msgpack.packb({"format": "msgpack"}))
    assert kind == "ok" and enc == "application/msgpack"
    assert msgpack.unpackb(data)["model"]["name"] == "lwr4-grasp"


def test_robot_files_of_a_meshed_robot(session):
    """A model written with its robot carries the URDF and meshes in its version folder (robot/)."""
    kind, data, _ = _get(session, "atp/model?model=iiwa-untrained")
    d = json.loads(data)
    files = {f["path"]: f for f in d["robot"]["files"]}
    assert d["robot"]["urdf"] == "robot/iiwa.urdf" and d["robot"]["missing"] == []
    meshes = sorted(p for p in files if p.startswith("robot/meshes/") and p.endswith(".obj"))
    assert len(meshes) >= 7 and set(d["robot"]["mesh_files"].values()) <= set(files)
    assert set(d["manifest"]["robot_files"]["files"]) <= set(files)          # every copied file listed
    kind, raw, enc = _get(session, f"atp/model/file?model=iiwa-untrained;path={meshes[3]}")
    assert kind == "ok" and enc == "application/octet-stream"
    assert hashlib.sha256(raw).hexdigest() == files[meshes[3]]["sha256"]
    assert d["demonstrations"] is None and "names no demonstration files" in d["demonstrations_note"]


def test_missing_demonstrations_are_a_note_not_an_error(session):
    kind, data, _ = _get(session, "atp/model?model=lost-demos")
    d = json.loads(data)
    assert kind == "ok" and d["demonstrations"] is None and "nowhere/demos.npz" in d["demonstrations_note"]


@pytest.mark.parametrize("selector, code, field", [
    ("atp/model/file?model=iiwa-untrained;path=../lwr4-grasp/v1/manifest.json", "invalid_argument", "path"),
    ("atp/model/file?model=iiwa-untrained;path=/etc/passwd", "invalid_argument", "path"),
    ("atp/model/file?model=iiwa-untrained", "invalid_argument", "path"),
    ("atp/model?model=nope", "unknown_model", "model"),
    ("atp/model?model=lwr4-grasp;version=9", "unknown_model", "version"),
    ("atp/model?model=lwr4-grasp;colour=red", "invalid_argument", "colour"),
])
def test_bad_requests_get_typed_errors(session, selector, code, field):
    kind, data, _ = _get(session, selector)
    assert kind == "err"
    err = json.loads(data)
    assert err["code"] == code and err["field"] == field, err
    assert _get(session, "atp/health")[0] == "ok"                     # still serving


def test_the_python_client(service):
    from atp_client import Client, InvalidArgument
    from atp_client.zconfig import ZenohSettings

    with Client(settings=ZenohSettings(mode="peer", connect=(service.endpoint,), multicast_scouting=False)) as c:
        c.wait_for_service(10)
        d = c.model_detail("iiwa-untrained")
        assert d["robot"]["name"] == "iiwa"
        raw = c.model_file(d["robot"]["urdf"], model="iiwa-untrained")
        assert hashlib.sha256(raw).hexdigest() == next(f["sha256"] for f in d["robot"]["files"]
                                                       if f["path"] == d["robot"]["urdf"])
        with pytest.raises(InvalidArgument, match="is not one of this model's robot files"):
            c.model_file("../secret", model="iiwa-untrained")


def test_the_page_loads_what_the_service_lists_for_urdfs_from_the_wild(tmp_path):
    """The files the service would send (URDF and meshes at their listed paths) load on the page's side
    with their meshes: the iiwa (relative mesh paths) and the Panda (package:// paths, fingers off the
    chain to its hand)."""
    import tempfile
    from atp_ui.robot import PageRobot

    for name, urdf_name, tip, joints in (
            ("kuka_iiwa", "model.urdf", "lbr_iiwa_link_7", [f"lbr_iiwa_joint_{i}" for i in range(1, 8)]),
            ("franka_panda", "panda.urdf", "panda_hand", [f"panda_joint{i}" for i in range(1, 8)])):
        version = tmp_path / name / "v1"
        shutil.copytree(_pybullet_data() / name, version / "robot")
        folder = assets.robot_folder(_Loaded(version, _Robot(version / "robot" / urdf_name)))
        assert folder.missing == ()
        page_side = tempfile.TemporaryDirectory()
        for rel in folder.files:                                   # what fetch_robot_files writes
            dst = Path(page_side.name, rel)
            dst.parent.mkdir(parents=True, exist_ok=True)
            dst.write_bytes(assets.robot_file_bytes(folder, rel))
        robot = {"name": name, "urdf": folder.urdf, "mesh_files": folder.mesh_files, "ee_link": tip,
                 "joint_names": joints}
        pr = PageRobot.from_folder(robot, page_side)
        try:
            assert len(pr.urdf.scene.geometry) >= 7, name           # the link meshes were found and loaded
            assert pr.cfg(np.zeros(7)).shape == (len(pr.actuated),)   # fingers held at 0
            assert pr.hand_path(np.zeros((2, 7))).shape == (2, 3)
        finally:
            pr.close()

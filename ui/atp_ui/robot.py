"""A model version's robot on the page's side: its files fetched from the service (`<prefix>/model/file`)
into a local folder, loaded with yourdfpy; its hand path kinematics. The page may run on another
machine than the service, so it never reads the model store.

Shapes: q (B, D) radians in the plan's joint order; hand paths (B, 3) metres, base frame.
"""

from __future__ import annotations

import hashlib
import tempfile
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

import numpy as np
import yourdfpy

from atp_client import Client

from atp_ui.kinematics import ChainFK


class RobotFilesError(RuntimeError):
    """The service's robot files are unusable (a listed path escapes the folder, a sha256 differs)."""


def _safe_local(root: Path, rel: str) -> Path:
    p = PurePosixPath(rel)
    if p.is_absolute() or ".." in p.parts or not p.parts:
        raise RobotFilesError(f"robot file path {rel!r} is not a plain relative path")
    return root.joinpath(*p.parts)


def fetch_robot_files(client: Client, detail: dict, folder: Path) -> Path:
    """Download every listed robot file of detail (a model reply) into folder, checking each sha256.
    Returns the local URDF path."""
    robot = detail["robot"]
    name, version = detail["model"]["name"], detail["model"]["version"]
    for f in robot["files"]:
        data = client.model_file(f["path"], model=name, version=version)
        if hashlib.sha256(data).hexdigest() != f["sha256"]:
            raise RobotFilesError(f"robot file {f['path']!r}: sha256 differs from the listing")
        dst = _safe_local(folder, f["path"])
        dst.parent.mkdir(parents=True, exist_ok=True)
        dst.write_bytes(data)
    return _safe_local(folder, robot["urdf"])


def load_urdf(root: Path, urdf_rel: str, mesh_files: dict[str, str]) -> yourdfpy.URDF:
    """The URDF at root/urdf_rel with its visual meshes; mesh_files maps each mesh filename written in
    the URDF to its listed path under root (the service resolved package:// and relative names)."""
    mesh_map = {k: str(_safe_local(root, v)) for k, v in mesh_files.items()}

    def resolve(fname: str) -> str:
        return mesh_map.get(fname, fname)

    return yourdfpy.URDF.load(str(_safe_local(root, urdf_rel)), build_scene_graph=True, load_meshes=True,
                              build_collision_scene_graph=False, load_collision_meshes=False,
                              filename_handler=resolve)


@dataclass
class PageRobot:
    """urdf: the yourdfpy model (meshes loaded) atp_ui.arm draws; fk: the hand path of plans;
    joint_names (D,): the plan's order; actuated (A,): yourdfpy's actuated joints (cfg())."""

    name: str
    urdf: yourdfpy.URDF
    fk: ChainFK
    joint_names: tuple[str, ...]
    actuated: tuple[str, ...]
    folder: tempfile.TemporaryDirectory

    @classmethod
    def load(cls, client: Client, detail: dict) -> "PageRobot":
        """Fetch the version's robot files from the service and load them."""
        folder = tempfile.TemporaryDirectory(prefix="atp-ui-robot-")
        try:
            fetch_robot_files(client, detail, Path(folder.name))
            return cls.from_folder(detail["robot"], folder)
        except BaseException:
            folder.cleanup()
            raise

    @classmethod
    def from_folder(cls, robot: dict, folder: tempfile.TemporaryDirectory) -> "PageRobot":
        """robot: the model reply's `robot` object; folder holds its files at their listed paths."""
        root = Path(folder.name)
        urdf = load_urdf(root, robot["urdf"], robot["mesh_files"])
        names = tuple(robot["joint_names"])
        fk = ChainFK.from_urdf(urdf, robot["ee_link"], names)
        return cls(name=robot["name"], urdf=urdf, fk=fk, joint_names=names,
                   actuated=tuple(urdf.actuated_joint_names), folder=folder)

    def cfg(self, q) -> np.ndarray:
        """One configuration q (D,) in plan order -> yourdfpy's actuated order (A,); others at 0."""
        index = {n: i for i, n in enumerate(self.joint_names)}
        q = np.asarray(q, dtype=np.float64)
        return np.array([q[index[n]] if n in index else 0.0 for n in self.actuated])

    def hand_path(self, positions) -> np.ndarray:
        """positions (T, D) rad -> (T, 3) m."""
        return self.fk.positions(np.asarray(positions, dtype=np.float64))

    def close(self) -> None:
        self.folder.cleanup()

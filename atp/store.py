"""The model store: one folder per model name, one sub-folder `v<N>` per version.

    <store>/<name>/v<N>/manifest.json   robot, joint names, dimensions, normalisation, training
                                        config, metrics, sha256 of the weights
    <store>/<name>/v<N>/weights.pt      state dict; loads with torch.load(weights_only=True)
    <store>/<name>/v<N>/robot/          the robot's URDF and the meshes it references (format 1 models
                                        written before this have none: they name a built-in robot)
    <store>/<name>/v<N>/report.json     (optional) the training report's numbers, PNGs beside it

A version is written into a hidden temporary folder and renamed into place in one step, so a
loader never sees half a model; a folder whose weights or robot files do not match the manifest's
sha256 is refused. A model is self-contained: loading it needs nothing but its folder.
"""

from __future__ import annotations

import hashlib
import json
import pickle
import os
import re
import shutil
import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import torch

from atp.errors import AtpError, ModelStoreError, UnknownModelError
from atp.robot.kinematics import Robot, get_robot, robot_from_urdf, with_home
from atp.learn.model import JointVAE, ModelConfig, Normalizer
from atp.robot.urdf import copy_robot_files, read_urdf

if TYPE_CHECKING:
    from atp.learn.demos import Demonstrations
    from atp.learn.pipeline import FitResult

FORMAT_VERSION = 1
MANIFEST = "manifest.json"
WEIGHTS = "weights.pt"
ROBOT_DIR = "robot"
VERSION_RE = re.compile(r"^v(\d+)$")
NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")
REQUIRED_KEYS = ("format", "name", "version", "robot", "joint_names", "model", "normalization", "weights")


@dataclass(frozen=True)
class LoadedModel:
    name: str
    version: int
    path: Path
    manifest: dict
    model: JointVAE
    robot: Robot

    @property
    def ident(self) -> str:
        return f"{self.name}/v{self.version}"


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def list_versions(store: Path, name: str) -> list[int]:
    d = Path(store) / name
    if not d.is_dir():
        return []
    return sorted(int(m.group(1)) for p in d.iterdir() if p.is_dir() and (m := VERSION_RE.match(p.name)))


def list_names(store: Path) -> list[str]:
    store = Path(store)
    if not store.is_dir():
        return []
    return sorted(p.name for p in store.iterdir() if p.is_dir() and NAME_RE.match(p.name) and list_versions(store, p.name))


def normalization_dict(norm: Normalizer) -> dict:
    return {k: getattr(norm, k).tolist() for k in ("joint_center", "joint_half_range", "goal_mean", "goal_std")}


def robot_manifest(robot: Robot, files: dict[str, str]) -> dict:
    """The manifest's description of the model's robot: its files (relative to the version folder, with
    sha256), the chain's ends and the limits the model was trained with."""
    urdf_rel = next(iter(files))
    return {
        "urdf": f"{ROBOT_DIR}/{urdf_rel}",
        "files": {f"{ROBOT_DIR}/{k}": v for k, v in files.items()},
        "ee_link": robot.ee_link,
        "base_link": robot.base_link,
        "source_urdf": str(robot.urdf_path),
        "source_sha256": sha256_file(robot.urdf_path),
        "lower": robot.lower.tolist(),
        "upper": robot.upper.tolist(),
        "velocity_limits": robot.velocity_limits.tolist(),
    }


def write_model(store: Path, name: str, model: JointVAE, robot: Robot, manifest_extra: dict,
                extra_files: dict[str, bytes] | None = None, extra_dirs: dict[str, Path] | None = None,
                allow_missing_meshes: bool = False) -> tuple[int, Path]:
    """Write a new version of `name` atomically, with a copy of the robot's URDF and meshes. Returns
    (version, folder).

    extra_files: file name -> bytes written beside the manifest; extra_dirs: folder name -> an
    existing folder copied in (the report's pictures).
    """
    if not NAME_RE.match(name):
        raise ModelStoreError(f"model name '{name}' must be 1-64 of [A-Za-z0-9_.-]", field="name")
    root = Path(store) / name
    root.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".incoming-", dir=root))
    try:
        torch.save(model.state_dict(), tmp / WEIGHTS)
        robot_files = copy_robot_files(read_urdf(robot.urdf_path), tmp / ROBOT_DIR,
                                       urdf_name=f"{_safe_file_name(robot.name)}.urdf",
                                       allow_missing_meshes=allow_missing_meshes)
        for fname, data in (extra_files or {}).items():
            (tmp / fname).write_bytes(data)
        for dname, src in (extra_dirs or {}).items():
            shutil.copytree(src, tmp / dname)
        manifest = {
            "format": FORMAT_VERSION,
            "name": name,
            "robot": robot.name,
            "joint_names": list(robot.joint_names),
            "home": robot.home.tolist(),
            "robot_files": robot_manifest(robot, robot_files),
            "num_waypoints": model.config.num_waypoints,
            "dof": model.config.dof,
            "model": model.config.to_dict(),
            "normalization": normalization_dict(model.normalizer),
            "weights": {"file": WEIGHTS, "sha256": sha256_file(tmp / WEIGHTS)},
            **manifest_extra,
        }
        for _ in range(100):
            version = (max(list_versions(store, name), default=0)) + 1
            manifest["version"] = version
            data = json.dumps(manifest, indent=2).encode()
            with open(tmp / MANIFEST, "wb") as f:
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
            _fsync_dir(tmp)
            try:
                os.rename(tmp, root / f"v{version}")  # fails if another writer took this version
            except OSError:
                if (root / f"v{version}").exists():
                    continue
                raise
            _fsync_dir(root)
            return version, root / f"v{version}"
        raise ModelStoreError(f"could not claim a version number for {name}")
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def _safe_file_name(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]", "_", name) or "robot"


def _robot_of(folder: Path, manifest: dict) -> Robot:
    """The model's robot: from its own URDF copy (checked against the manifest's sha256), or for models
    written before robots were stored, the built-in robot the manifest names."""
    home = manifest.get("home")
    spec = manifest.get("robot_files")
    if spec is None:
        robot = get_robot(manifest["robot"])
        if home is not None:
            robot = with_home(robot, home)
        return robot
    for rel, digest in spec["files"].items():
        path = (folder / rel).resolve()
        if not path.is_relative_to(folder.resolve()):
            raise ModelStoreError(f"{folder}: robot file {rel} lies outside the version folder")
        if not path.is_file():
            raise ModelStoreError(f"{folder}: robot file {rel} missing")
        if sha256_file(path) != digest:
            raise ModelStoreError(f"{folder}: robot file {rel} does not match the manifest's sha256")
    names = manifest["joint_names"]
    robot = robot_from_urdf(folder / spec["urdf"], spec["ee_link"], name=manifest["robot"], home=home,
                            base_link=spec.get("base_link"),
                            joint_limits={n: (lo, hi) for n, lo, hi in zip(names, spec["lower"], spec["upper"])},
                            velocity_limits=dict(zip(names, spec["velocity_limits"])))
    return robot


def read_manifest(folder: Path) -> dict:
    try:
        manifest = json.loads((folder / MANIFEST).read_text())
    except FileNotFoundError:
        raise ModelStoreError(f"{folder}: no {MANIFEST}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ModelStoreError(f"{folder}: {MANIFEST} is not valid JSON ({e})") from None
    if not isinstance(manifest, dict):
        raise ModelStoreError(f"{folder}: {MANIFEST} is not an object")
    missing = [k for k in REQUIRED_KEYS if k not in manifest]
    if missing:
        raise ModelStoreError(f"{folder}: {MANIFEST} lacks {missing}")
    if manifest["format"] != FORMAT_VERSION:
        raise ModelStoreError(f"{folder}: format {manifest['format']} is not {FORMAT_VERSION}")
    return manifest


def load_version(folder: Path) -> LoadedModel:
    """Load one version folder, checking the weights' sha256 against the manifest."""
    folder = Path(folder)
    manifest = read_manifest(folder)
    weights = folder / manifest["weights"].get("file", WEIGHTS)
    if not weights.is_file():
        raise ModelStoreError(f"{folder}: weights file {weights.name} missing")
    digest = sha256_file(weights)
    if digest != manifest["weights"].get("sha256"):
        raise ModelStoreError(f"{folder}: weights sha256 {digest[:12]}... does not match the manifest")
    try:
        robot = _robot_of(folder, manifest)
        if tuple(manifest["joint_names"]) != robot.joint_names:
            raise ModelStoreError(f"{folder}: joint names do not match robot {robot.name}")
        config = ModelConfig.from_dict(manifest["model"])
        n = manifest["normalization"]
        model = JointVAE(config, Normalizer(n["joint_center"], n["joint_half_range"], n["goal_mean"], n["goal_std"]))
    except ModelStoreError:
        raise
    except AtpError as e:
        raise ModelStoreError(f"{folder}: cannot build the model's robot ({e.message})") from None
    except (KeyError, TypeError, ValueError, RuntimeError) as e:
        raise ModelStoreError(f"{folder}: cannot build the model ({type(e).__name__}: {e})") from None
    try:
        state = torch.load(weights, map_location="cpu", weights_only=True)
    except (RuntimeError, OSError, EOFError, pickle.UnpicklingError) as e:
        raise ModelStoreError(f"{folder}: weights file cannot be read ({type(e).__name__}: {e})") from None
    try:
        model.load_state_dict(state)
    except (KeyError, TypeError, RuntimeError) as e:
        raise ModelStoreError(f"{folder}: weights do not fit the manifest's model ({type(e).__name__}: {e})") from None
    model.eval()
    return LoadedModel(name=manifest["name"], version=int(manifest["version"]), path=folder, manifest=manifest,
                       model=model, robot=robot)


def _version_folder(store: Path, name: str, version: int | None) -> Path:
    versions = list_versions(store, name)
    if not versions:
        raise UnknownModelError(f"no model '{name}' in {store}", field="model")
    v = versions[-1] if version is None else version
    if v not in versions:
        raise UnknownModelError(f"model '{name}' has no version {v} (has {versions})", field="model")
    return Path(store) / name / f"v{v}"


def model_robot(store: Path, name: str, version: int | None = None) -> Robot:
    """The robot of a stored model (its URDF copy, limits and home) without loading the network."""
    folder = _version_folder(store, name, version)
    manifest = read_manifest(folder)
    try:
        return _robot_of(folder, manifest)
    except ModelStoreError:
        raise
    except AtpError as e:
        raise ModelStoreError(f"{folder}: cannot build the model's robot ({e.message})") from None
    except (KeyError, TypeError, ValueError) as e:
        raise ModelStoreError(f"{folder}: cannot build the model's robot ({type(e).__name__}: {e})") from None


def load_model(store: Path, name: str, version: int | None = None) -> LoadedModel:
    """The given version of `name` (default: the newest)."""
    return load_version(_version_folder(store, name, version))


def _sha(paths) -> list[str]:
    return [sha256_file(Path(p)) for p in paths]


def store_result(store: Path, name: str, result: FitResult, robot: Robot, demos: Demonstrations,
                 demo_paths, report: dict, report_dir: Path | None = None,
                 allow_missing_meshes: bool = False) -> tuple[int, Path]:
    """Write the model, its manifest (with metrics) and the report into a new version of `name`."""
    extra = {
        "training": result.training.to_dict(),
        "augmentation": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(result.augmentation).items()},
        "demonstrations": {"files": [str(p) for p in demo_paths], "sha256": _sha(demo_paths),
                           "labels": list(demos.labels), "count": demos.count,
                           "source_waypoints": list(demos.source_lengths)},
        "goal_region": result.region.to_dict(),
        "metrics": {k: report[k] for k in ("demo_codes", "kl_per_channel", "informative_channels",
                                           "raw_goal_error_m", "training_seconds")},
        "demo_codes": report["demo_codes"],
        "demo_z": report["demo_z"],
    }
    files = {"report.json": json.dumps(report, indent=2).encode(),
             "history.json": json.dumps(result.history.to_dict()).encode()}
    dirs = {"report": report_dir} if report_dir is not None else None
    return write_model(store, name, result.model, robot, extra, extra_files=files, extra_dirs=dirs,
                       allow_missing_meshes=allow_missing_meshes)

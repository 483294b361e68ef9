"""The model store: one folder per model name, one sub-folder `v<N>` per version.

    <store>/<name>/v<N>/manifest.json   robot, joint names, dimensions, normalisation, training
                                        config, metrics, sha256 of the weights
    <store>/<name>/v<N>/weights.pt      state dict; loads with torch.load(weights_only=True)
    <store>/<name>/v<N>/report.json     (optional) the training report's numbers, PNGs beside it

A version is written into a hidden temporary folder and renamed into place in one step, so a
loader never sees half a model; a folder whose weights do not match the manifest's sha256 is refused.
"""

from __future__ import annotations

import hashlib
import json
import pickle
import os
import re
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import torch

from atp.errors import ModelStoreError, UnknownModelError
from atp.kinematics import Robot, get_robot
from atp.model import JointVAE, ModelConfig, Normalizer

FORMAT_VERSION = 1
MANIFEST = "manifest.json"
WEIGHTS = "weights.pt"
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


def write_model(store: Path, name: str, model: JointVAE, robot: Robot, manifest_extra: dict,
                extra_files: dict[str, bytes] | None = None, extra_dirs: dict[str, Path] | None = None) -> tuple[int, Path]:
    """Write a new version of `name` atomically. Returns (version, folder).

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
        robot = get_robot(manifest["robot"])
        if tuple(manifest["joint_names"]) != robot.joint_names:
            raise ModelStoreError(f"{folder}: joint names do not match robot {robot.name}")
        config = ModelConfig.from_dict(manifest["model"])
        n = manifest["normalization"]
        model = JointVAE(config, Normalizer(n["joint_center"], n["joint_half_range"], n["goal_mean"], n["goal_std"]))
    except ModelStoreError:
        raise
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


def load_model(store: Path, name: str, version: int | None = None) -> LoadedModel:
    """The given version of `name` (default: the newest)."""
    versions = list_versions(store, name)
    if not versions:
        raise UnknownModelError(f"no model '{name}' in {store}", field="model")
    v = versions[-1] if version is None else version
    if v not in versions:
        raise UnknownModelError(f"model '{name}' has no version {v} (has {versions})", field="model")
    return load_version(Path(store) / name / f"v{v}")

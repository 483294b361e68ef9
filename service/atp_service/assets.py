"""What a remote client needs to draw a model version: its robot as files (URDF and meshes) and the
demonstrations it was trained on, with their hand paths. Pure functions over a loaded model and the
file system; no zenoh (the server wraps them as `<prefix>/model` and `<prefix>/model/file`).

Path safety: a client can only ever get a file this module listed, i.e. the model's URDF and the mesh
files the URDF names, and only when they resolve (symlinks followed) inside the robot folder: the
version folder when the URDF was copied into it, else the folder of the built-in robot's URDF.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

import numpy as np

from atp.learn.demos import load_many
from atp.errors import AtpError, InvalidArgumentError
from atp.store import LoadedModel, sha256_file

MAX_ROBOT_FILE_BYTES = 64 * 1024 * 1024      # a mesh larger than this is listed as missing, never sent
URI_PREFIXES = ("file://", "package://")


@dataclass(frozen=True)
class RobotFolder:
    """root: the folder every served file lies in; urdf: the URDF's path relative to root;
    files: relative path -> absolute path; mesh_files: the URDF's mesh filename -> relative path;
    missing: mesh filenames that do not resolve to a file inside root."""

    root: Path
    urdf: str
    files: dict[str, Path]
    mesh_files: dict[str, str]
    missing: tuple[str, ...]


def _inside(path: Path, root: Path) -> bool:
    try:
        path.resolve().relative_to(root.resolve())
        return True
    except ValueError:
        return False


def robot_root(loaded: LoadedModel) -> Path:
    """The version folder when the model carries its own URDF copy, else the built-in URDF's folder."""
    urdf = Path(loaded.robot.urdf_path)
    return Path(loaded.path) if _inside(urdf, Path(loaded.path)) else urdf.parent


def _mesh_candidates(filename: str, urdf_dir: Path, root: Path) -> list[Path]:
    """Where a URDF mesh filename may point: relative to the URDF; for package:// URIs also with the
    package name dropped or kept, relative to the URDF's folder and to the robot folder."""
    name = filename
    for prefix in URI_PREFIXES:
        if name.startswith(prefix):
            rest = name[len(prefix):]
            if prefix == "file://":
                return [Path(rest)] if Path(rest).is_absolute() else [urdf_dir / rest]
            parts = PurePosixPath(rest).parts
            tails = [PurePosixPath(*parts[1:])] if len(parts) > 1 else []
            tails.append(PurePosixPath(rest))
            return [base / t for t in tails for base in (urdf_dir, root)]
    p = Path(name)
    return [p] if p.is_absolute() else [urdf_dir / p]


def urdf_mesh_filenames(urdf_text: str) -> list[str]:
    """Every distinct `<mesh filename=...>` of the URDF, in document order."""
    try:
        tree = ET.fromstring(urdf_text)
    except ET.ParseError as e:
        raise AtpError(f"the model's URDF cannot be parsed: {e}") from None
    seen: dict[str, None] = {}
    for mesh in tree.iter("mesh"):
        f = mesh.get("filename")
        if f:
            seen.setdefault(f, None)
    return list(seen)


def urdf_base_link(urdf_text: str) -> str | None:
    """The link that is no joint's child (None when there is not exactly one)."""
    tree = ET.fromstring(urdf_text)
    links = [l.get("name") for l in tree.findall("link")]
    children = {c.get("link") for j in tree.findall("joint") for c in j.findall("child")}
    roots = [l for l in links if l not in children]
    return roots[0] if len(roots) == 1 else None


def robot_folder(loaded: LoadedModel) -> RobotFolder:
    """The files a client may fetch for this version's robot."""
    root = robot_root(loaded)
    urdf_path = Path(loaded.robot.urdf_path)
    urdf_rel = urdf_path.resolve().relative_to(root.resolve()).as_posix()
    files = {urdf_rel: urdf_path.resolve()}
    mesh_files: dict[str, str] = {}
    missing: list[str] = []
    for filename in urdf_mesh_filenames(urdf_path.read_text()):
        found = None
        for cand in _mesh_candidates(filename, urdf_path.parent, root):
            if cand.is_file() and _inside(cand, root) and cand.stat().st_size <= MAX_ROBOT_FILE_BYTES:
                found = cand.resolve()
                break
        if found is None:
            missing.append(filename)
            continue
        rel = found.relative_to(root.resolve()).as_posix()
        files[rel] = found
        mesh_files[filename] = rel
        for extra in _material_files(found):
            if _inside(extra, root) and extra.stat().st_size <= MAX_ROBOT_FILE_BYTES:
                files.setdefault(extra.resolve().relative_to(root.resolve()).as_posix(), extra.resolve())
    # A model that carries its robot lists every file it copied (materials included), sha256-checked on load.
    for rel in ((loaded.manifest.get("robot_files") or {}).get("files") or {}):
        p = Path(loaded.path) / rel
        if p.is_file() and _inside(p, root) and p.stat().st_size <= MAX_ROBOT_FILE_BYTES:
            files.setdefault(p.resolve().relative_to(root.resolve()).as_posix(), p.resolve())
    return RobotFolder(root=root, urdf=urdf_rel, files=files, mesh_files=mesh_files, missing=tuple(missing))


def _material_files(mesh: Path) -> list[Path]:
    """The files an .obj mesh pulls in beside itself: its `mtllib` material files and their texture maps
    (`map_Kd` ...), so the page draws the mesh in its colours."""
    if mesh.suffix.lower() != ".obj":
        return []
    out = []
    try:
        libs = [line.split(None, 1)[1].strip() for line in mesh.read_text(errors="replace").splitlines()
                if line.startswith("mtllib ") and len(line.split(None, 1)) == 2]
        for lib in libs:
            mtl = mesh.parent / lib
            if not mtl.is_file():
                continue
            out.append(mtl)
            for line in mtl.read_text(errors="replace").splitlines():
                parts = line.strip().split()
                if len(parts) >= 2 and parts[0].lower().startswith("map_") and (mtl.parent / parts[-1]).is_file():
                    out.append(mtl.parent / parts[-1])
    except OSError:
        return out
    return out


def robot_files_doc(loaded: LoadedModel, folder: RobotFolder) -> dict:
    """The `robot` object of the model reply (wire.RobotFiles)."""
    urdf_text = Path(loaded.robot.urdf_path).read_text()
    return {
        "name": loaded.robot.name, "ee_link": loaded.robot.ee_link, "base_link": urdf_base_link(urdf_text),
        "joint_names": list(loaded.robot.joint_names), "urdf": folder.urdf,
        "files": [{"path": rel, "bytes": p.stat().st_size, "sha256": sha256_file(p)} for rel, p in folder.files.items()],
        "mesh_files": folder.mesh_files, "missing": list(folder.missing),
    }


def robot_file_bytes(folder: RobotFolder, path: str) -> bytes:
    """The bytes of one listed file; anything not listed (other files, '..', absolute paths) is refused."""
    rel = PurePosixPath(path)
    if rel.is_absolute() or ".." in rel.parts or rel.as_posix() not in folder.files:
        raise InvalidArgumentError(f"path: {path!r} is not one of this model's robot files "
                                   f"({sorted(folder.files)})", field="path")
    return folder.files[rel.as_posix()].read_bytes()


def demonstration_paths(loaded: LoadedModel, store: Path) -> tuple[list[Path] | None, str | None]:
    """The manifest's demonstration files, found as written, or relative to the store, the store's
    parent (training usually runs from the repository root) or the version folder; each must match its
    sha256 in the manifest. Returns (paths, None) or (None, why not)."""
    demos = loaded.manifest.get("demonstrations") or {}
    names, digests = demos.get("files") or [], demos.get("sha256") or []
    if not names:
        return None, "the manifest names no demonstration files"
    found = []
    for i, name in enumerate(names):
        p = Path(name)
        cands = [p] if p.is_absolute() else [Path(loaded.path) / p, Path(store) / p, Path(store).parent / p, p]
        want = digests[i] if i < len(digests) else None
        hit = next((c for c in cands if c.is_file() and (want is None or sha256_file(c) == want)), None)
        if hit is None:
            return None, f"demonstration file {name!r} not found (or its sha256 differs) near the model store"
        found.append(hit)
    return found, None


def demonstrations_doc(loaded: LoadedModel, store: Path) -> tuple[list[dict] | None, str | None]:
    """The model's demonstrations with their hand paths (the model's FK) and latent codes."""
    paths, why = demonstration_paths(loaded, store)
    if paths is None:
        return None, why
    try:
        demos = load_many(paths, loaded.robot)
    except AtpError as e:
        return None, f"demonstrations cannot be read: {e.message}"
    n, t, d = demos.positions.shape
    ee = loaded.robot.fk(demos.positions.reshape(n * t, d)).reshape(n, t, 3)
    codes = loaded.manifest.get("demo_codes")
    zs = loaded.manifest.get("demo_z")
    out = []
    for i in range(n):
        out.append({"label": demos.labels[i],
                    "c": int(codes[i]) if codes is not None and i < len(codes) else None,
                    "z": [float(v) for v in zs[i]] if zs is not None and i < len(zs) else None,
                    "positions": demos.positions[i].tolist(), "ee_positions_m": np.asarray(ee[i]).tolist()})
    return out, None

"""URDF files as they are found in the wild: parse, pick the arm's chain, resolve and copy meshes.

A URDF is read with the standard XML parser (so that a file that does not parse is reported with its
line), into plain records of its links, joints and geometry. Elements atp has no use for
(`<transmission>`, `<gazebo>`, `<ros2_control>`, materials, inertials) are skipped. The arm is the
path of joints from the root link (often `world` or `base_link`) to the tip link the user names; every
joint off that path (fingers, passive and mimic joints) is ignored.

Mesh references are resolved the ways ROS and PyBullet do: `package://PKG/rel` against the URDF's
folder and its ancestors (a folder named PKG, or one holding PKG), `file://` absolute paths, and paths
relative to the URDF. `copy_robot_files` writes a self-contained copy (the URDF with its meshes beside
it, the mesh references rewritten as relative paths) for a model version folder.

Transforms: (4, 4) homogeneous, metres; axes (3,) unit vectors in the joint frame.
"""

from __future__ import annotations

import hashlib
import math
import re
import shutil
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from atp.errors import InvalidArgumentError

MOVABLE_TYPES = ("revolute", "continuous")           # joints atp plans for
UNSUPPORTED_CHAIN_TYPES = ("prismatic", "floating", "planar")
KNOWN_TYPES = ("fixed",) + MOVABLE_TYPES + UNSUPPORTED_CHAIN_TYPES
MTL_RE = re.compile(rb"^\s*mtllib\s+(.+?)\s*$", re.MULTILINE)


class UrdfError(InvalidArgumentError):
    """A URDF file cannot be used: the message names the file, the element and (when parsing) the line."""

    def __init__(self, message: str, field: str = "robot"):
        super().__init__(message, field=field)


@dataclass(frozen=True)
class Geometry:
    """One visual or collision element. kind: box | cylinder | sphere | mesh.

    origin (4, 4) in the link frame; size (3,) box edge lengths; radius, length (m); filename as
    written in the URDF, mesh_path where it was found (None if nowhere), scale (3,)."""

    kind: str
    origin: np.ndarray
    size: np.ndarray | None = None
    radius: float | None = None
    length: float | None = None
    filename: str | None = None
    mesh_path: Path | None = None
    scale: np.ndarray | None = None


@dataclass(frozen=True)
class Link:
    name: str
    visuals: tuple[Geometry, ...] = ()
    collisions: tuple[Geometry, ...] = ()


@dataclass(frozen=True)
class Joint:
    """origin (4, 4): child frame in the parent frame at q = 0; axis (3,) unit, in the joint frame.
    lower/upper (rad) and velocity (rad/s) are None where the URDF gives none."""

    name: str
    type: str
    parent: str
    child: str
    origin: np.ndarray
    axis: np.ndarray
    lower: float | None
    upper: float | None
    velocity: float | None
    effort: float | None
    mimic: str | None
    line: int | None

    @property
    def movable(self) -> bool:
        return self.type != "fixed"


@dataclass(frozen=True)
class UrdfDescription:
    path: Path
    name: str
    links: dict[str, Link]
    joints: dict[str, Joint]
    root: str
    _parent_joint: dict[str, str] = field(repr=False, default_factory=dict)   # child link -> joint name

    def children(self, link: str) -> list[Joint]:
        return [j for j in self.joints.values() if j.parent == link]

    def leaves(self) -> list[str]:
        parents = {j.parent for j in self.joints.values()}
        return [name for name in self.links if name not in parents]

    def path_to(self, link: str) -> list[Joint]:
        """The joints from the root link to `link`, in order."""
        out = []
        while link != self.root:
            joint = self.joints[self._parent_joint[link]]
            out.append(joint)
            link = joint.parent
        return out[::-1]

    def movable_count(self, link: str) -> int:
        return sum(j.movable for j in self.path_to(link))

    def mesh_geometries(self) -> list[Geometry]:
        return [g for l in self.links.values() for g in l.visuals + l.collisions if g.kind == "mesh"]


# --- parsing ----------------------------------------------------------------------------------------
def _floats(text: str | None, n: int, what: str, path: Path, default=None) -> np.ndarray:
    if text is None:
        if default is None:
            raise UrdfError(f"{path}: {what} is missing")
        return np.asarray(default, dtype=np.float64)
    try:
        values = np.array([float(v) for v in text.split()], dtype=np.float64)
    except ValueError:
        raise UrdfError(f"{path}: {what} = '{text}' is not {n} numbers") from None
    if values.shape != (n,) or not np.all(np.isfinite(values)):
        raise UrdfError(f"{path}: {what} = '{text}' is not {n} finite numbers")
    return values


def _float_attr(el: ET.Element, key: str, what: str, path: Path) -> float | None:
    v = el.get(key)
    if v is None:
        return None
    try:
        x = float(v)
    except ValueError:
        raise UrdfError(f"{path}: {what} {key}='{v}' is not a number") from None
    if not np.isfinite(x):
        raise UrdfError(f"{path}: {what} {key}='{v}' is not finite")
    return x


def rpy_rows(rpy) -> tuple[float, ...]:
    """URDF roll-pitch-yaw (fixed axes x, y, z) -> the rotation Rz(yaw) Ry(pitch) Rx(roll) row-major (9
    floats)."""
    r, p, y = (float(v) for v in rpy)
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return (cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr,
            sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr,
            -sp, cp * sr, cp * cr)


def rpy_matrix(rpy: np.ndarray) -> np.ndarray:
    """URDF roll-pitch-yaw (fixed axes x, y, z) -> (3, 3) rotation Rz(yaw) Ry(pitch) Rx(roll)."""
    return np.array(rpy_rows(rpy)).reshape(3, 3)


def _origin(el: ET.Element | None, what: str, path: Path) -> np.ndarray:
    t = np.eye(4)
    if el is None:
        return t
    t[:3, 3] = _floats(el.get("xyz"), 3, f"{what} origin xyz", path, default=(0, 0, 0))
    t[:3, :3] = rpy_matrix(_floats(el.get("rpy"), 3, f"{what} origin rpy", path, default=(0, 0, 0)))
    return t


def resolve_mesh(filename: str, urdf_dir: Path) -> Path | None:
    """Where a mesh reference points on this machine, or None. `package://PKG/rel` is looked up as
    <dir>/PKG/rel and (for a folder named PKG) <dir>/rel for the URDF's folder and each ancestor, then
    as <urdf_dir>/rel (PyBullet's reading); `file://` is an absolute path; anything else is relative
    to the URDF."""
    if filename.startswith("file://"):
        p = Path(filename[len("file://"):])
        return p if p.is_file() else None
    if filename.startswith("package://"):
        rest = filename[len("package://"):]
        pkg, _, rel = rest.partition("/")
        for d in (urdf_dir, *urdf_dir.parents):
            for cand in (d / pkg / rel, d / rel if d.name == pkg else None):
                if cand is not None and cand.is_file():
                    return cand
        cand = urdf_dir / rest
        return cand if cand.is_file() else None
    p = Path(filename)
    cand = p if p.is_absolute() else urdf_dir / p
    return cand if cand.is_file() else None


def _geometry(el: ET.Element, what: str, path: Path) -> Geometry | None:
    geom = el.find("geometry")
    if geom is None or len(geom) == 0:
        return None
    origin = _origin(el.find("origin"), what, path)
    shape = geom[0]
    if shape.tag == "box":
        return Geometry("box", origin, size=_floats(shape.get("size"), 3, f"{what} box size", path))
    if shape.tag == "cylinder":
        return Geometry("cylinder", origin, radius=_float_attr(shape, "radius", f"{what} cylinder", path),
                        length=_float_attr(shape, "length", f"{what} cylinder", path))
    if shape.tag == "sphere":
        return Geometry("sphere", origin, radius=_float_attr(shape, "radius", f"{what} sphere", path))
    if shape.tag == "mesh":
        filename = shape.get("filename")
        if not filename:
            raise UrdfError(f"{path}: {what} mesh has no filename")
        scale = _floats(shape.get("scale"), 3, f"{what} mesh scale", path, default=(1, 1, 1))
        return Geometry("mesh", origin, filename=filename, mesh_path=resolve_mesh(filename, path.parent), scale=scale)
    return None    # capsules and other extensions: not geometry atp uses


def _parse_tree(path: Path) -> ET.Element:
    """The <robot> element; a file that is not XML is refused with the line and column."""
    try:
        data = path.read_bytes()
    except OSError as e:
        raise UrdfError(f"{path}: cannot read: {e.strerror or e}") from None
    try:
        root = ET.fromstring(data)
    except ET.ParseError as e:
        raise UrdfError(f"{path}: not well-formed XML: {e}") from None
    if root.tag != "robot":
        raise UrdfError(f"{path}: the root element is <{root.tag}>, expected <robot>")
    return root


def _joint_lines(data: bytes) -> dict[str, int]:
    """Line of each `<joint name="...">` in the file, for messages (best effort)."""
    lines = {}
    for no, line in enumerate(data.splitlines(), start=1):
        for m in re.finditer(rb"<joint\b[^>]*?\bname\s*=\s*[\"']([^\"']+)[\"']", line):
            lines.setdefault(m.group(1).decode(errors="replace"), no)
    return lines


def read_urdf(path) -> UrdfDescription:
    """Parse a URDF file into its links, joints and geometry. Raises UrdfError naming what is wrong."""
    path = Path(path).resolve()
    if not path.is_file():
        raise UrdfError(f"{path}: no such URDF file")
    root = _parse_tree(path)
    lines = _joint_lines(path.read_bytes())
    name = root.get("name") or path.stem
    links: dict[str, Link] = {}
    for el in root.findall("link"):
        lname = el.get("name")
        if not lname:
            raise UrdfError(f"{path}: a <link> has no name")
        if lname in links:
            raise UrdfError(f"{path}: link '{lname}' is defined twice")
        vis = tuple(g for v in el.findall("visual") if (g := _geometry(v, f"link '{lname}' visual", path)))
        col = tuple(g for c in el.findall("collision") if (g := _geometry(c, f"link '{lname}' collision", path)))
        links[lname] = Link(lname, vis, col)
    if not links:
        raise UrdfError(f"{path}: no <link> elements")
    joints: dict[str, Joint] = {}
    parent_joint: dict[str, str] = {}
    for el in root.findall("joint"):
        jname = el.get("name")
        if not jname:
            raise UrdfError(f"{path}: a <joint> has no name")
        where = f"joint '{jname}'" + (f" (line {lines[jname]})" if jname in lines else "")
        jtype = el.get("type")
        if jtype not in KNOWN_TYPES:
            raise UrdfError(f"{path}: {where} has type '{jtype}', expected one of {list(KNOWN_TYPES)}")
        parent, child = el.find("parent"), el.find("child")
        if parent is None or child is None or not parent.get("link") or not child.get("link"):
            raise UrdfError(f"{path}: {where} needs <parent link=...> and <child link=...>")
        p_name, c_name = parent.get("link"), child.get("link")
        for role, lname in (("parent", p_name), ("child", c_name)):
            if lname not in links:
                raise UrdfError(f"{path}: {where} names {role} link '{lname}', which is not defined")
        if c_name in parent_joint:
            raise UrdfError(f"{path}: link '{c_name}' is the child of two joints "
                            f"('{parent_joint[c_name]}' and '{jname}')")
        axis = _floats(el.find("axis").get("xyz") if el.find("axis") is not None else None, 3,
                       f"{where} axis", path, default=(1, 0, 0))
        if jtype in MOVABLE_TYPES + ("prismatic",):
            norm = np.linalg.norm(axis)
            if norm < 1e-9:
                raise UrdfError(f"{path}: {where} has a zero axis")
            axis = axis / norm
        limit = el.find("limit")
        lower = upper = velocity = effort = None
        if limit is not None:
            lower = _float_attr(limit, "lower", f"{where} limit", path)
            upper = _float_attr(limit, "upper", f"{where} limit", path)
            velocity = _float_attr(limit, "velocity", f"{where} limit", path)
            effort = _float_attr(limit, "effort", f"{where} limit", path)
        if jtype == "continuous":
            lower = upper = None           # a continuous joint's limit element carries effort/velocity only
        mimic = el.find("mimic")
        joints[jname] = Joint(jname, jtype, p_name, c_name, _origin(el.find("origin"), where, path), axis,
                              lower, upper, velocity, effort, mimic.get("joint") if mimic is not None else None,
                              lines.get(jname))
        parent_joint[c_name] = jname
    roots = [l for l in links if l not in parent_joint]
    if len(roots) != 1:
        raise UrdfError(f"{path}: expected one root link (a tree), found {len(roots)}: {roots[:10]}")
    desc = UrdfDescription(path=path, name=name, links=links, joints=joints, root=roots[0], _parent_joint=parent_joint)
    # A cycle would leave some link unreachable from the root.
    reached, todo = {roots[0]}, [roots[0]]
    while todo:
        for j in desc.children(todo.pop()):
            if j.child not in reached:
                reached.add(j.child)
                todo.append(j.child)
    if len(reached) != len(links):
        raise UrdfError(f"{path}: links {sorted(set(links) - reached)[:10]} are not connected to the root "
                        f"'{roots[0]}'")
    return desc


# --- the arm's chain --------------------------------------------------------------------------------
def tip_candidates(desc: UrdfDescription) -> list[str]:
    """Leaf links, those with the most movable joints on their path first."""
    return sorted(desc.leaves(), key=lambda l: (-desc.movable_count(l), l))


def default_tip(desc: UrdfDescription) -> str:
    """The one obvious tip: the only leaf link, or the only leaf with the most movable joints on its path.
    Raises UrdfError listing the candidates otherwise."""
    leaves = tip_candidates(desc)
    if len(leaves) == 1:
        return leaves[0]
    best = desc.movable_count(leaves[0])
    top = [l for l in leaves if desc.movable_count(l) == best]
    if len(top) == 1:
        return top[0]
    raise UrdfError(f"{desc.path}: no single obvious tip link; name one with --ee-link (leaf links, most "
                    f"joints first: {leaves[:12]})", field="ee_link")


def check_link(desc: UrdfDescription, link: str, what: str = "ee_link") -> None:
    if link not in desc.links:
        import difflib

        close = difflib.get_close_matches(link, list(desc.links), n=5, cutoff=0.4)
        hint = f"; did you mean {close}?" if close else ""
        raise UrdfError(f"{desc.path}: link '{link}' is not in the URDF{hint} (leaf links: "
                        f"{tip_candidates(desc)[:12]}; all links: {list(desc.links)[:40]})", field=what)


def chain_joints(desc: UrdfDescription, ee_link: str, base_link: str | None = None) -> list[Joint]:
    """Every joint (fixed ones included) on the path base_link -> ee_link, in order; the base defaults to
    the URDF's root link. Refuses prismatic/floating/planar or mimic joints on the path."""
    check_link(desc, ee_link)
    path = desc.path_to(ee_link)
    if base_link is not None and base_link != desc.root:
        check_link(desc, base_link, "base_link")
        names = [j.parent for j in path]
        if base_link not in names:
            raise UrdfError(f"{desc.path}: base link '{base_link}' is not on the path from '{desc.root}' to "
                            f"'{ee_link}' ({names + [ee_link]})", field="base_link")
        path = path[names.index(base_link):]
    for j in path:
        if j.type in UNSUPPORTED_CHAIN_TYPES:
            raise UrdfError(f"{desc.path}: joint '{j.name}' on the chain to '{ee_link}' is {j.type}; atp plans for "
                            "revolute and continuous joints only", field="ee_link")
        if j.mimic is not None:
            raise UrdfError(f"{desc.path}: joint '{j.name}' on the chain to '{ee_link}' mimics '{j.mimic}'; "
                            "a mimic joint cannot be planned independently", field="ee_link")
    if not any(j.movable for j in path):
        raise UrdfError(f"{desc.path}: the path to '{ee_link}' has no movable joint", field="ee_link")
    return path


def chain_limits(joints: list[Joint], position_overrides: dict | None = None,
                 velocity_overrides: dict | None = None) -> tuple[list[str], np.ndarray, np.ndarray, np.ndarray]:
    """The movable joints' names, lower (D,), upper (D,) rad and velocity limits (D,) rad/s, overrides
    (name -> (lower, upper) / rad/s) taking precedence. Raises UrdfError naming every joint that still
    has no limit."""
    position_overrides = dict(position_overrides or {})
    velocity_overrides = dict(velocity_overrides or {})
    movable = [j for j in joints if j.movable]
    names = [j.name for j in movable]
    for over, what in ((position_overrides, "joint limit"), (velocity_overrides, "velocity limit")):
        unknown = sorted(set(over) - set(names))
        if unknown:
            raise UrdfError(f"{what} override for {unknown}, which are not joints of the chain {names}",
                            field="joint_limits" if what == "joint limit" else "velocity_limits")
    lower, upper, vel, missing_pos, missing_vel = [], [], [], [], []
    for j in movable:
        lo, hi = position_overrides.get(j.name, (j.lower, j.upper))
        v = velocity_overrides.get(j.name, j.velocity)
        if lo is None or hi is None:
            missing_pos.append(f"{j.name} ({j.type}{', line ' + str(j.line) if j.line else ''})")
        elif not lo < hi:
            raise UrdfError(f"joint '{j.name}': lower limit {lo} is not below upper limit {hi}", field="joint_limits")
        if v is None or not v > 0:
            missing_vel.append(f"{j.name}{' (line ' + str(j.line) + ')' if j.line else ''}")
        lower.append(np.nan if lo is None else lo)
        upper.append(np.nan if hi is None else hi)
        vel.append(np.nan if v is None else v)
    problems = []
    if missing_pos:
        problems.append(f"no position limits for {missing_pos} (give them with --joint-limit NAME=LOWER:UPPER, rad)")
    if missing_vel:
        problems.append(f"no positive velocity limit for {missing_vel} (give it with --velocity-limit NAME=RAD_PER_S)")
    if problems:
        raise UrdfError("; ".join(problems), field="joint_limits")
    return names, np.array(lower), np.array(upper), np.array(vel)


# --- a self-contained copy ----------------------------------------------------------------------------
def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _mtl_files(mesh: Path) -> list[Path]:
    """Material libraries an .obj file names (PyBullet reads them for colours)."""
    if mesh.suffix.lower() != ".obj":
        return []
    try:
        head = mesh.read_bytes()
    except OSError:
        return []
    out = []
    for m in MTL_RE.finditer(head):
        cand = mesh.parent / m.group(1).decode(errors="replace")
        if cand.is_file():
            out.append(cand)
    return out


def copy_robot_files(desc: UrdfDescription, dest: Path, urdf_name: str = "robot.urdf",
                     allow_missing_meshes: bool = False) -> dict[str, str]:
    """Write the URDF into `dest` with every mesh it references copied under `dest/meshes/` and the
    references rewritten as relative paths. Returns {relative path: sha256} of every file written, the
    URDF first. A mesh that cannot be found is an error unless `allow_missing_meshes` (its reference is
    then left as it was)."""
    dest = Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    found = {}
    missing = []
    for g in desc.mesh_geometries():
        if g.mesh_path is None:
            missing.append(g.filename)
        else:
            found[g.filename] = g.mesh_path.resolve()
    if missing and not allow_missing_meshes:
        raise UrdfError(f"{desc.path}: meshes not found (looked beside the URDF and in its parent folders): "
                        f"{sorted(set(missing))[:8]}", field="robot")
    files: dict[str, str] = {}
    rel_of: dict[Path, str] = {}
    if found:
        sources = sorted(set(found.values()) | {m for p in set(found.values()) for m in _mtl_files(p)})
        common = Path(*Path(sources[0]).parent.parts)
        for s in sources:
            while not s.is_relative_to(common):
                common = common.parent
        for s in sources:
            rel = "meshes/" + s.relative_to(common).as_posix()
            target = dest / rel
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(s, target)
            rel_of[s] = rel
    text = desc.path.read_text(encoding="utf-8", errors="replace")

    def rewrite(m: re.Match) -> str:
        fname = m.group(2)
        return m.group(1) + rel_of[found[fname]] + m.group(3) if fname in found else m.group(0)

    text = re.sub(r"""(<mesh\b[^>]*?\bfilename\s*=\s*["'])([^"']+)(["'])""", rewrite, text)
    data = text.encode("utf-8")
    (dest / urdf_name).write_bytes(data)
    files[urdf_name] = sha256_bytes(data)
    for rel in sorted(rel_of.values()):
        files[rel] = sha256_bytes((dest / rel).read_bytes())
    return files

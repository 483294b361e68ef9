"""Robot kinematics from URDF: batched end-effector FK, its Jacobian, joint and velocity limits.

Any arm from its URDF (atp.robot.urdf parses it): the chain root -> tip link is compiled once into per-joint
static transforms and axes and evaluated in float64 numpy (planning needs FK and a Jacobian many times
per query; pytorch-kinematics' per-call overhead is ~100x the arithmetic for one 7-joint arm).
pytorch-kinematics is the reference implementation; tests check both against PyBullet.

Shapes: q (B, D) radians; positions (B, P=3) metres; poses (B, 4, 4); jacobians (B, 6, D), rows
0-2 linear (m/rad), rows 3-5 angular (rad/rad), base frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import lru_cache
from pathlib import Path

import numpy as np

from atp.errors import InvalidArgumentError

ROBOTS_DIR = Path(__file__).parent / "builtin"


@dataclass(frozen=True)
class CompiledChain:
    """A serial chain of D revolute joints: T_ee = S_0 R_0(q_0) S_1 R_1(q_1) ... S_{D-1} R(q_{D-1}) S_tail.

    static: (D, 4, 4) fixed transform before each joint's rotation; axes: (D, 3) unit joint axes in
    the joint frame; tail: (4, 4) fixed transform from the last joint to the end-effector frame.
    """

    static: np.ndarray
    axes: np.ndarray
    tail: np.ndarray

    @property
    def dof(self) -> int:
        return self.static.shape[0]

    def __post_init__(self):
        # S_i R_i(q) = S_i [I + sin(q) K_i + (1 - cos(q)) K_i^2] (Rodrigues), so each joint's local
        # transform is three precomputed matrices weighted by sin and cos: a few whole-array
        # operations instead of per-element assembly (per-call overhead dominates at B = 1).
        k = np.zeros((self.dof, 3, 3))
        a = self.axes
        k[:, 0, 1], k[:, 0, 2], k[:, 1, 2] = -a[:, 2], a[:, 1], -a[:, 0]
        k[:, 1, 0], k[:, 2, 0], k[:, 2, 1] = a[:, 2], -a[:, 1], a[:, 0]
        s_rot = self.static[:, :3, :3]
        base = np.zeros((self.dof, 4, 4))
        base[:, :3, :3] = s_rot
        base[:, :3, 3] = self.static[:, :3, 3]
        base[:, 3, 3] = 1.0
        sin_part = np.zeros((self.dof, 4, 4))
        sin_part[:, :3, :3] = s_rot @ k
        cos_part = np.zeros((self.dof, 4, 4))
        cos_part[:, :3, :3] = s_rot @ k @ k
        object.__setattr__(self, "_base", base)
        object.__setattr__(self, "_sin_part", sin_part)
        object.__setattr__(self, "_cos_part", cos_part)

    def frames(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """q (B, D) -> (ee pose (B, 4, 4), joint origins (B, D, 3), world joint axes (B, D, 3)).

        Rotating about a joint's own axis moves neither its origin nor its axis, so both are read
        off the accumulated transform after that joint.
        """
        return self.frames_of(self.joint_transforms(q))

    def frames_of(self, acc: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """`frames` from joint transforms acc (B, D, 4, 4) (`joint_transforms`) already computed."""
        origins = acc[..., :3, 3]
        world_axes = np.einsum("bdij,dj->bdi", acc[..., :3, :3], self.axes)
        return acc[:, -1] @ self.tail, origins, world_axes

    def joint_transforms(self, q: np.ndarray) -> np.ndarray:
        """q (B, D) -> (B, D, 4, 4): S_0 R_0(q_0) ... S_i R_i(q_i), the frame of joint i's child link in the
        base frame (every link's frame is one of these times a fixed offset: `link_placements`)."""
        s = np.sin(q)[..., None, None]
        c1 = (1.0 - np.cos(q))[..., None, None]
        local = self._base + s * self._sin_part + c1 * self._cos_part     # S_i R_i(q_i), (B, D, 4, 4)
        acc = np.empty_like(local)
        t = local[:, 0]
        acc[:, 0] = t
        for i in range(1, self.dof):
            t = t @ local[:, i]
            acc[:, i] = t
        return acc


def _jacobian_from_frames(pose: np.ndarray, origins: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """Geometric Jacobian (B, 6, D) of revolute joints: linear a_i x (p_ee - o_i), angular a_i.
    pose (B, 4, 4), origins (B, D, 3), axes (B, D, 3). (np.cross costs ~15 us of overhead per call.)"""
    r = pose[:, None, :3, 3] - origins
    jac = np.empty((pose.shape[0], 6, origins.shape[1]))
    ax, ay, az = axes[..., 0], axes[..., 1], axes[..., 2]
    rx, ry, rz = r[..., 0], r[..., 1], r[..., 2]
    jac[:, 0] = ay * rz - az * ry
    jac[:, 1] = az * rx - ax * rz
    jac[:, 2] = ax * ry - ay * rx
    jac[:, 3] = ax
    jac[:, 4] = ay
    jac[:, 5] = az
    return jac


@dataclass(frozen=True)
class Robot:
    """A robot arm: joints in order, limits, home posture, and its kinematics.

    lower, upper: (D,) radians; velocity_limits: (D,) rad/s; home: (D,) radians. The chain runs from
    `base_link` (the URDF's root link unless chosen) to `ee_link`; positions are in base_link's frame.
    """

    name: str
    urdf_path: Path
    ee_link: str
    joint_names: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    velocity_limits: np.ndarray
    home: np.ndarray
    chain: CompiledChain = field(repr=False)
    base_link: str | None = None

    @property
    def dof(self) -> int:
        return len(self.joint_names)

    # --- kinematics (pure functions of q) ------------------------------------------------------
    def _as_batch(self, q) -> np.ndarray:
        """q (..., D) -> (B, D) float64, B the product of the leading dimensions."""
        q = np.asarray(q, dtype=np.float64)
        if q.ndim == 0 or q.shape[-1] != self.dof:
            raise InvalidArgumentError(
                f"q: expected (..., {self.dof}) joint values for {self.name}, got shape {q.shape}", field="q"
            )
        return q.reshape(-1, self.dof)

    def fk_pose(self, q) -> np.ndarray:
        """q (..., D) radians -> end-effector pose (..., 4, 4), base frame."""
        pose = self.chain.frames(self._as_batch(q))[0]
        return pose.reshape(np.shape(q)[:-1] + (4, 4))

    def fk(self, q) -> np.ndarray:
        """q (..., D) radians -> end-effector position (..., 3) metres."""
        return self.fk_pose(q)[..., :3, 3]

    def jacobian(self, q) -> np.ndarray:
        """q (..., D) -> geometric Jacobian (..., 6, D) of the end-effector frame origin, base frame."""
        jac = self.fk_and_jacobian(q)[1]
        return jac.reshape(np.shape(q)[:-1] + (6, self.dof))

    def fk_and_jacobian(self, q) -> tuple[np.ndarray, np.ndarray]:
        """q (..., D) -> (pose (B, 4, 4), jacobian (B, 6, D)), B the flattened leading dimensions, from one
        pass over the chain."""
        pose, origins, axes = self.chain.frames(self._as_batch(q))
        return pose, _jacobian_from_frames(pose, origins, axes)

    def fk_and_jacobian_of(self, acc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """fk_and_jacobian from joint transforms acc (B, D, 4, 4) already computed (`chain.joint_transforms`)."""
        pose, origins, axes = self.chain.frames_of(acc)
        return pose, _jacobian_from_frames(pose, origins, axes)

    def within_limits(self, q, slack: float = 0.0) -> np.ndarray:
        """q (..., D) -> (...) bool, all joints within [lower - slack, upper + slack]."""
        q = np.asarray(q)
        return np.all((q >= self.lower - slack) & (q <= self.upper + slack), axis=-1)

    # --- reference implementation --------------------------------------------------------------
    def pk_chain(self):
        """The pytorch-kinematics SerialChain (float64) this robot was compiled from."""
        return _pk_chain(str(self.urdf_path), self.ee_link, self.base_link or "")


@lru_cache(maxsize=None)
def _pk_chain(urdf_path: str, ee_link: str, base_link: str = ""):
    import pytorch_kinematics as pk
    import torch

    chain = pk.build_serial_chain_from_urdf(Path(urdf_path).read_bytes(), ee_link, base_link)
    return chain.to(dtype=torch.float64)


def compile_chain(joints) -> CompiledChain:
    """Fold a path of URDF joints (atp.robot.urdf.Joint, root to tip, fixed ones included) into per-joint
    static transforms and axes, in float64: the fixed frames between two movable joints go into the
    next one's static transform, those after the last into the tail."""
    statics, axes = [], []
    acc = np.eye(4)
    for j in joints:
        acc = acc @ j.origin
        if j.movable:
            statics.append(acc)
            axes.append(np.asarray(j.axis, dtype=np.float64))
            acc = np.eye(4)
    return CompiledChain(static=np.stack(statics), axes=np.stack(axes), tail=acc)


@dataclass(frozen=True)
class LinkPlacement:
    """Where one link of the URDF sits relative to the arm's chain: its frame is
    `J_joint(q) @ offsets[k]`, J_i the base-frame transform after chain joint i (`joint_transforms`),
    J_-1 the identity (the link is fixed to the base). offsets (P, 4, 4): P = 1 for links moved by chain
    joints and fixed joints only. A link behind a movable joint off the chain (a finger, a passive joint)
    is placed at that joint's rest (0, moved inside its limits) first; behind a prismatic one the
    remaining offsets are its lower and upper limits (2^p for p such joints), so that geometry fitted
    to all P poses covers the whole travel."""

    link: str
    joint: int
    offsets: np.ndarray
    via_off_chain: tuple[str, ...] = ()

    @property
    def rest(self) -> np.ndarray:
        return self.offsets[0]


def _joint_motion(joint, value: float) -> np.ndarray:
    """A URDF joint's own motion (4, 4) at position `value` (rad or m), after its origin."""
    t = np.eye(4)
    if joint.type in ("revolute", "continuous"):
        a = np.asarray(joint.axis, dtype=np.float64)
        k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
        t[:3, :3] = np.eye(3) + np.sin(value) * k + (1 - np.cos(value)) * k @ k
    elif joint.type == "prismatic":
        t[:3, 3] = np.asarray(joint.axis, dtype=np.float64) * value
    return t


def _rest_value(joint) -> float:
    lo = joint.lower if joint.lower is not None else -np.inf
    hi = joint.upper if joint.upper is not None else np.inf
    return float(np.clip(0.0, lo, hi))


def link_placements(desc, chain: list) -> list[LinkPlacement]:
    """Every link of the URDF tree below the chain's base link (`chain`: the joints of `chain_joints`,
    root to tip, fixed ones included), placed relative to the chain's movable joints, in tree order.
    Links off the chain follow the chain up to where they branch off; floating and planar joints off
    the chain end the walk (their links are not placed)."""
    movable = [j.name for j in chain if j.movable]
    index = {name: i for i, name in enumerate(movable)}
    on_chain = {j.name for j in chain}
    base = chain[0].parent
    out = [LinkPlacement(base, -1, np.eye(4)[None])]
    todo = [(base, -1, np.eye(4)[None], ())]
    while todo:
        link, j, offs, via = todo.pop(0)
        for joint in desc.children(link):
            if joint.name in on_chain and joint.movable:
                child = (joint.child, index[joint.name], np.eye(4)[None], via)
            elif joint.type == "fixed":
                child = (joint.child, j, offs @ joint.origin, via)
            elif joint.type in ("revolute", "continuous"):
                child = (joint.child, j, offs @ joint.origin @ _joint_motion(joint, _rest_value(joint)),
                         via + (joint.name,))
            elif joint.type == "prismatic":
                rest = offs @ joint.origin @ _joint_motion(joint, _rest_value(joint))
                ends = [offs @ joint.origin @ _joint_motion(joint, v)
                        for v in (joint.lower, joint.upper) if v is not None]
                child = (joint.child, j, np.concatenate([rest, *ends]), via + (joint.name,))
            else:
                continue
            out.append(LinkPlacement(child[0], child[1], child[2], child[3]))
            todo.append(child)
    return out


def link_poses(chain: CompiledChain, placements: list[LinkPlacement], q: np.ndarray) -> np.ndarray:
    """q (B, D) -> (B, L, 4, 4): every placed link's frame (at its rest offset) in the base frame."""
    acc = chain.joint_transforms(np.asarray(q, dtype=np.float64))
    b = acc.shape[0]
    out = np.empty((b, len(placements), 4, 4))
    for k, pl in enumerate(placements):
        out[:, k] = pl.rest if pl.joint < 0 else acc[:, pl.joint] @ pl.rest
    return out


def robot_from_urdf(urdf_path, ee_link: str | None = None, name: str | None = None, home=None,
                    base_link: str | None = None, joint_limits: dict | None = None,
                    velocity_limits: dict | None = None) -> Robot:
    """The arm of a URDF: the chain from its root (or `base_link`) to `ee_link` (default: the URDF's one
    obvious tip). joint_limits: name -> (lower, upper) rad and velocity_limits: name -> rad/s override
    the URDF's. home (D,) rad defaults to the zero posture moved inside the limits. Raises UrdfError."""
    from atp.robot.urdf import chain_joints, chain_limits, default_tip, read_urdf

    desc = read_urdf(urdf_path)
    tip = ee_link or default_tip(desc)
    joints = chain_joints(desc, tip, base_link)
    names, lower, upper, vel = chain_limits(joints, joint_limits, velocity_limits)
    if home is None:
        home = np.clip(np.zeros(len(names)), lower, upper)
    home = np.asarray(home, dtype=np.float64)
    if home.shape != (len(names),) or not np.all(np.isfinite(home)):
        raise InvalidArgumentError(f"home: expected {len(names)} finite joint values for {names}, got shape "
                                   f"{home.shape}", field="home")
    return Robot(
        name=name or desc.name,
        urdf_path=desc.path,
        ee_link=tip,
        joint_names=tuple(names),
        lower=lower,
        upper=upper,
        velocity_limits=vel,
        home=home,
        chain=compile_chain(joints),
        base_link=joints[0].parent,
    )


def _iiwa_urdf() -> Path:
    import pybullet_data

    return Path(pybullet_data.getDataPath()) / "kuka_iiwa" / "model.urdf"


# Home postures of the built-in robots: the paper demonstrations' start (hand raised in front of the
# robot, elbow bent). A model's own home is its demonstrations' start, kept in its manifest.
LWR4_HOME = (1.5708, 0.0, 0.0, -1.7, 0.0, -1.0, 0.0)
IIWA_HOME = (-1.5708, 0.35, 0.0, -1.35, 0.0, 0.9, 0.0)
# The pybullet_data iiwa URDF says 10 rad/s for every joint; the iiwa 14's data sheet says these.
IIWA14_VELOCITY_LIMITS_DEG_S = (85, 85, 100, 75, 130, 135, 135)

ROBOT_NAMES = ("lwr4", "iiwa")


@lru_cache(maxsize=None)
def get_robot(name: str) -> Robot:
    """A built-in robot (`lwr4` or `iiwa`)."""
    if name == "lwr4":
        return robot_from_urdf(ROBOTS_DIR / "lwr4.urdf", "lwr4_flange", name="lwr4", home=LWR4_HOME)
    if name == "iiwa":
        names = [f"lbr_iiwa_joint_{i}" for i in range(1, 8)]
        return robot_from_urdf(_iiwa_urdf(), "lbr_iiwa_link_7", name="iiwa", home=IIWA_HOME,
                               velocity_limits=dict(zip(names, np.radians(IIWA14_VELOCITY_LIMITS_DEG_S))))
    raise InvalidArgumentError(f"unknown robot '{name}': a built-in name {ROBOT_NAMES} or a path to a .urdf file",
                               field="robot")


def resolve_robot(spec: str, ee_link: str | None = None, name: str | None = None, home=None,
                  joint_limits: dict | None = None, velocity_limits: dict | None = None) -> Robot:
    """A robot from the command line: a built-in name, or a URDF path (with its tip link and overrides)."""
    if spec in ROBOT_NAMES and not Path(spec).is_file():
        robot = get_robot(spec)
        if ee_link not in (None, robot.ee_link) or joint_limits or velocity_limits:
            robot = robot_from_urdf(robot.urdf_path, ee_link or robot.ee_link, name=name or robot.name,
                                    home=robot.home if ee_link in (None, robot.ee_link) else None,
                                    joint_limits=joint_limits,
                                    velocity_limits=velocity_limits or dict(zip(robot.joint_names, robot.velocity_limits)))
        elif name:
            robot = replace(robot, name=name)
        if home is not None:
            robot = with_home(robot, home)
        return robot
    path = Path(spec)
    if path.suffix.lower() != ".urdf" and not path.is_file():
        raise InvalidArgumentError(f"unknown robot '{spec}': a built-in name {ROBOT_NAMES} or a path to a .urdf "
                                   "file", field="robot")
    return robot_from_urdf(path, ee_link, name=name, home=home, joint_limits=joint_limits,
                           velocity_limits=velocity_limits)


def with_home(robot: Robot, home) -> Robot:
    """The same robot with another home posture (D,) rad, checked against its limits."""
    home = np.asarray(home, dtype=np.float64)
    if home.shape != (robot.dof,) or not np.all(np.isfinite(home)):
        raise InvalidArgumentError(f"home: expected {robot.dof} finite joint values for {list(robot.joint_names)}, "
                                   f"got shape {home.shape}", field="home")
    if not robot.within_limits(home, slack=1e-9):
        bad = [n for n, v, lo, hi in zip(robot.joint_names, home, robot.lower, robot.upper) if not lo <= v <= hi]
        raise InvalidArgumentError(f"home: joints {bad} are outside their limits", field="home")
    return replace(robot, home=home)

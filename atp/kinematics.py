"""Robot kinematics from URDF: batched end-effector FK, its Jacobian, joint and velocity limits.

The URDF is parsed by pytorch-kinematics, which is also the reference implementation. The hot path
(planning needs FK and a Jacobian many times per query) runs on a chain compiled once from that parse
into per-joint static transforms and axes, evaluated in float64 numpy: pytorch-kinematics' per-call
overhead is ~100x the arithmetic for one 7-joint arm. Tests check both against PyBullet.

Shapes: q (B, D) radians; positions (B, P=3) metres; poses (B, 4, 4); jacobians (B, 6, D), rows
0-2 linear (m/rad), rows 3-5 angular (rad/rad), base frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

from atp.errors import InvalidArgumentError

ROBOTS_DIR = Path(__file__).parent / "robots"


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
        s = np.sin(q)[..., None, None]
        c1 = (1.0 - np.cos(q))[..., None, None]
        local = self._base + s * self._sin_part + c1 * self._cos_part     # S_i R_i(q_i), (B, D, 4, 4)
        acc = np.empty_like(local)
        t = local[:, 0]
        acc[:, 0] = t
        for i in range(1, self.dof):
            t = t @ local[:, i]
            acc[:, i] = t
        origins = acc[..., :3, 3]
        world_axes = np.einsum("bdij,dj->bdi", acc[..., :3, :3], self.axes)
        return t @ self.tail, origins, world_axes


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

    lower, upper: (D,) radians; velocity_limits: (D,) rad/s; home: (D,) radians.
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

    def within_limits(self, q, slack: float = 0.0) -> np.ndarray:
        """q (..., D) -> (...) bool, all joints within [lower - slack, upper + slack]."""
        q = np.asarray(q)
        return np.all((q >= self.lower - slack) & (q <= self.upper + slack), axis=-1)

    # --- reference implementation --------------------------------------------------------------
    def pk_chain(self):
        """The pytorch-kinematics SerialChain (float64) this robot was compiled from."""
        return _pk_chain(str(self.urdf_path), self.ee_link)


@lru_cache(maxsize=None)
def _pk_chain(urdf_path: str, ee_link: str):
    import pytorch_kinematics as pk
    import torch

    chain = pk.build_serial_chain_from_urdf(Path(urdf_path).read_bytes(), ee_link)
    return chain.to(dtype=torch.float64)


def _compile(chain) -> CompiledChain:
    """Fold a pytorch-kinematics SerialChain into per-joint static transforms and axes.

    pytorch-kinematics composes each frame as parent @ link_offset @ joint_offset @ motion(q); we
    fold the fixed frames between joints into the next joint's static transform.
    """
    statics, axes = [], []
    acc = np.eye(4)
    for frame in chain._serial_frames:  # the chain's frames root -> end effector, in order
        lo = frame.link.offset.get_matrix()[0].cpu().numpy() if frame.link.offset is not None else np.eye(4)
        jo = frame.joint.offset.get_matrix()[0].cpu().numpy() if frame.joint.offset is not None else np.eye(4)
        acc = acc @ lo @ jo
        if frame.joint.joint_type == "revolute":
            statics.append(acc)
            axes.append(frame.joint.axis.detach().cpu().numpy().astype(np.float64))
            acc = np.eye(4)
        elif frame.joint.joint_type != "fixed":
            raise InvalidArgumentError(f"unsupported joint type {frame.joint.joint_type}", field="urdf")
    axes = np.stack(axes)
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    return CompiledChain(static=np.stack(statics), axes=axes, tail=acc)


def load_robot(
    name: str,
    urdf_path: Path,
    ee_link: str,
    home,
    velocity_limits=None,
) -> Robot:
    chain = _pk_chain(str(urdf_path), ee_link)
    lower, upper = (np.asarray(v, dtype=np.float64) for v in chain.get_joint_limits())
    vel = velocity_limits
    if vel is None:
        vel = np.asarray(chain.get_joint_velocity_limits()[1], dtype=np.float64)
    return Robot(
        name=name,
        urdf_path=Path(urdf_path),
        ee_link=ee_link,
        joint_names=tuple(chain.get_joint_parameter_names()),
        lower=lower,
        upper=upper,
        velocity_limits=np.asarray(vel, dtype=np.float64),
        home=np.asarray(home, dtype=np.float64),
        chain=_compile(chain),
    )


def _iiwa_urdf() -> Path:
    import pybullet_data

    return Path(pybullet_data.getDataPath()) / "kuka_iiwa" / "model.urdf"


# Home postures: the demonstrations' start (hand raised in front of the robot, elbow bent).
LWR4_HOME = (1.5708, 0.0, 0.0, -1.7, 0.0, -1.0, 0.0)
IIWA_HOME = (-1.5708, 0.35, 0.0, -1.35, 0.0, 0.9, 0.0)
# The pybullet_data iiwa URDF says 10 rad/s for every joint; the iiwa 14's data sheet says these.
IIWA14_VELOCITY_LIMITS_DEG_S = (85, 85, 100, 75, 130, 135, 135)

ROBOT_NAMES = ("lwr4", "iiwa")


@lru_cache(maxsize=None)
def get_robot(name: str) -> Robot:
    """The named robot (`lwr4` or `iiwa`)."""
    if name == "lwr4":
        return load_robot("lwr4", ROBOTS_DIR / "lwr4.urdf", "lwr4_flange", LWR4_HOME)
    if name == "iiwa":
        return load_robot(
            "iiwa", _iiwa_urdf(), "lbr_iiwa_link_7", IIWA_HOME,
            velocity_limits=np.radians(IIWA14_VELOCITY_LIMITS_DEG_S),
        )
    raise InvalidArgumentError(f"unknown robot '{name}', expected one of {ROBOT_NAMES}", field="robot")

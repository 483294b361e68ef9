"""PyBullet world: any arm from its URDF (its own collision geometry), for the paper's arms on a table
with stand-ins for the paper's objects. All PyBullet calls of
the harness go through here; PyBullet's quaternions (x, y, z, w) never leave this module."""

from __future__ import annotations

from contextlib import contextmanager

import numpy as np
import pybullet as p
import pybullet_data

from atp.errors import InvalidArgumentError
from atp.robot.kinematics import Robot
from atp.plan.obstacles import Obstacle
from atp_sim.config import DEFAULT_FORCE_NM, FORCE_SCALE, POSITION_GAIN, VELOCITY_GAIN

SIM_TIMESTEP_S = 1.0 / 240.0
TABLE_TOP_Z_M = 0.0
# Stand-ins for the paper's objects, base frame, metres: real collision bodies named "table", "bottle"
# and "bag" (a grasp target's own collision is excluded by name: `exclude`).
TABLE_HALF_EXTENTS_M = (0.4, 0.25, 0.02)
TABLE_CENTER_M = (0.0, -0.7, TABLE_TOP_Z_M - 0.02)
BOTTLE_RADIUS_M, BOTTLE_HEIGHT_M = 0.035, 0.25
BOTTLE_CENTER_M = (0.25, -0.7, 0.125)
BAG_HALF_EXTENTS_M = (0.1, 0.05, 0.08)
BAG_CENTER_M = (-0.25, -0.7, 0.08)
PAPER_OBJECTS = (
    Obstacle("box", TABLE_CENTER_M, half_extents=TABLE_HALF_EXTENTS_M, name="table", field="objects.table"),
    Obstacle("cylinder", BOTTLE_CENTER_M, radius=BOTTLE_RADIUS_M, height=BOTTLE_HEIGHT_M, name="bottle",
             field="objects.bottle"),
    Obstacle("box", BAG_CENTER_M, half_extents=BAG_HALF_EXTENTS_M, name="bag", field="objects.bag"),
)
OBJECT_COLOURS = {"table": [0.6, 0.45, 0.3, 1], "bottle": [0.2, 0.6, 0.9, 0.6], "bag": [0.8, 0.3, 0.3, 0.6]}
SCENE_COLOUR = [0.5, 0.5, 0.55, 0.7]
MAX_CONTACT_DISTANCE_M = 0.5        # distance queries look this far


class World:
    """A headless (or GUI) PyBullet client with one robot loaded at the base-frame origin."""

    def __init__(self, robot: Robot, gui: bool = False, with_objects: bool = True):
        self.robot = robot
        self.client = p.connect(p.GUI if gui else p.DIRECT)
        p.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=self.client)
        p.setTimeStep(SIM_TIMESTEP_S, physicsClientId=self.client)
        p.setGravity(0, 0, -9.81, physicsClientId=self.client)
        # Link inertias from the collision geometry and the URDF's masses, not from its <inertia>: URDFs
        # in the wild carry placeholders (pybullet_data's Panda: 0.1 kg m^2 on every link) under which
        # its motors, capped at the URDF's efforts, lost joints by up to 0.3 rad; measured, the lwr4 tracks
        # as before (1e-4 rad) and the Panda to 5e-4 rad instead.
        self.body = p.loadURDF(str(robot.urdf_path), useFixedBase=True,
                               physicsClientId=self.client)
        names = {}
        for j in range(p.getNumJoints(self.body, physicsClientId=self.client)):
            info = p.getJointInfo(self.body, j, physicsClientId=self.client)
            names[info[1].decode()] = j
            if info[12].decode() == robot.ee_link:
                self.ee_index = j
        self.joint_indices = [names[n] for n in robot.joint_names]
        # Movable joints off the arm's chain (fingers, passive joints) are held where they are.
        self.other_joints = [j for n, j in names.items() if n not in robot.joint_names and
                             p.getJointInfo(self.body, j, physicsClientId=self.client)[2] != p.JOINT_FIXED]
        efforts = [p.getJointInfo(self.body, j, physicsClientId=self.client)[10] for j in self.joint_indices]
        self.effort_limits_nm = np.array([e if e > 0 else DEFAULT_FORCE_NM for e in efforts], dtype=np.float64)
        d = len(self.joint_indices)
        self._gains = ([POSITION_GAIN] * d, [VELOCITY_GAIN] * d)
        self._forces = (self.effort_limits_nm * FORCE_SCALE).tolist()
        self.scene_bodies: dict[str, int] = {}      # name -> body id of every scene body (objects included)
        self.excluded: set[str] = set()
        self.scene_obstacles: list[Obstacle] = []
        self.with_objects = with_objects
        self.link_names = {-1: p.getBodyInfo(self.body, physicsClientId=self.client)[0].decode()}
        for j in range(p.getNumJoints(self.body, physicsClientId=self.client)):
            self.link_names[j] = p.getJointInfo(self.body, j, physicsClientId=self.client)[12].decode()
        if with_objects:
            self.set_scene([])
        if self.other_joints:
            rest = [p.getJointState(self.body, j, physicsClientId=self.client)[0] for j in self.other_joints]
            p.setJointMotorControlArray(self.body, self.other_joints, p.POSITION_CONTROL, targetPositions=rest,
                                        physicsClientId=self.client)
        self.reset(robot.home)

    def _add_body(self, o: Obstacle, colour) -> int:
        c = self.client
        if o.shape == "sphere":
            kw = dict(shapeType=p.GEOM_SPHERE, radius=o.radius)
        elif o.shape == "box":
            kw = dict(shapeType=p.GEOM_BOX, halfExtents=list(o.half_extents))
        else:
            kw = dict(shapeType=p.GEOM_CYLINDER, radius=o.radius)
        col = p.createCollisionShape(**kw, **({"height": o.height} if o.shape == "cylinder" else {}),
                                     physicsClientId=c)
        vis = p.createVisualShape(**kw, **({"length": o.height} if o.shape == "cylinder" else {}), rgbaColor=colour,
                                  physicsClientId=c)
        quat = p.getQuaternionFromEuler(list(o.rpy)) if o.rpy is not None else [0, 0, 0, 1]
        return p.createMultiBody(0, col, vis, basePosition=list(o.center), baseOrientation=quat, physicsClientId=c)

    def set_scene(self, obstacles, exclude=()) -> list[str]:
        """Replace the scene's collision bodies: the paper's objects (if this world has them) and
        `obstacles` (atp.plan.obstacles.Obstacle; unnamed ones become `obstacle_<i>`). Bodies named in
        `exclude` (a grasp target) do not collide with the arm. -> the bodies' names."""
        for body in self.scene_bodies.values():
            p.removeBody(body, physicsClientId=self.client)
        self.scene_bodies = {}
        items = [(o, OBJECT_COLOURS[o.name]) for o in PAPER_OBJECTS] if self.with_objects else []
        items += [(o, SCENE_COLOUR) for o in obstacles]
        for i, (o, colour) in enumerate(items):
            name = o.name or f"obstacle_{i - (len(PAPER_OBJECTS) if self.with_objects else 0)}"
            if name in self.scene_bodies:
                raise InvalidArgumentError(f"two scene bodies are named '{name}'", field="obstacles")
            self.scene_bodies[name] = self._add_body(o, colour)
        unknown = sorted(set(exclude) - set(self.scene_bodies))
        if unknown:
            raise InvalidArgumentError(f"exclude names {unknown}, which are not scene bodies "
                                       f"{sorted(self.scene_bodies)}", field="exclude")
        self.excluded = set(exclude)
        for name in self.excluded:
            for link in self.link_names:
                p.setCollisionFilterPair(self.body, self.scene_bodies[name], link, -1, 0, physicsClientId=self.client)
        self.scene_obstacles = [o for o, _ in items]
        return list(self.scene_bodies)

    def contacts(self) -> list[tuple[str, str, float]]:
        """Contacts between the arm and the (not excluded) scene bodies now: (body name, link name, depth m)."""
        out = []
        for name, body in self.scene_bodies.items():
            if name in self.excluded:
                continue
            for cp in p.getContactPoints(self.body, body, physicsClientId=self.client):
                out.append((name, self.link_names.get(cp[3], str(cp[3])), max(0.0, -cp[8])))
        return out

    def scene_distances(self, max_distance_m: float = MAX_CONTACT_DISTANCE_M) -> dict[str, float]:
        """The arm's (URDF collision geometry, every link) distance to each scene body now, m (negative:
        penetration); bodies farther than max_distance_m read max_distance_m. Uses the current joints."""
        out = {}
        for name, body in self.scene_bodies.items():
            pts = p.getClosestPoints(self.body, body, max_distance_m, physicsClientId=self.client)
            out[name] = min((cp[8] for cp in pts), default=max_distance_m)
        return out

    def set_joints(self, q) -> None:
        """Put the arm at q (D,) without stepping the physics (for geometric queries)."""
        for j, v in zip(self.joint_indices, q):
            p.resetJointState(self.body, j, float(v), 0.0, physicsClientId=self.client)
        p.performCollisionDetection(physicsClientId=self.client)

    def close(self) -> None:
        if self.client is not None:
            p.disconnect(physicsClientId=self.client)
            self.client = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # --- state ----------------------------------------------------------------------------------
    def reset(self, q) -> None:
        for j, v in zip(self.joint_indices, q):
            p.resetJointState(self.body, j, float(v), 0.0, physicsClientId=self.client)
        p.setJointMotorControlArray(self.body, self.joint_indices, p.POSITION_CONTROL,
                                    targetPositions=list(map(float, q)), physicsClientId=self.client)

    def joint_state(self) -> tuple[np.ndarray, np.ndarray]:
        """(positions (D,) rad, velocities (D,) rad/s)."""
        states = p.getJointStates(self.body, self.joint_indices, physicsClientId=self.client)
        return np.array([s[0] for s in states]), np.array([s[1] for s in states])

    def ee_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """End-effector link frame (not its COM): (position (3,) m, rotation (3, 3))."""
        st = p.getLinkState(self.body, self.ee_index, computeForwardKinematics=True, physicsClientId=self.client)
        rot = np.array(p.getMatrixFromQuaternion(st[5])).reshape(3, 3)
        return np.array(st[4]), rot

    def command(self, q, qd=None) -> None:
        """Position control towards q (D,) with optional velocity feed-forward qd (D,)."""
        kwargs = {}
        if qd is not None:
            kwargs["targetVelocities"] = list(map(float, qd))
        p.setJointMotorControlArray(self.body, self.joint_indices, p.POSITION_CONTROL,
                                    targetPositions=list(map(float, q)), physicsClientId=self.client,
                                    positionGains=[0.3] * len(q), **kwargs)

    def track(self, q, qd) -> None:
        """The controller's position motor: towards q (D,) rad with velocity feed-forward qd (D,) rad/s,
        stiff gains and each joint's force capped at its (scaled) URDF effort limit."""
        p.setJointMotorControlArray(self.body, self.joint_indices, p.POSITION_CONTROL,
                                    targetPositions=np.asarray(q, dtype=float).tolist(),
                                    targetVelocities=np.asarray(qd, dtype=float).tolist(),
                                    positionGains=self._gains[0], velocityGains=self._gains[1], forces=self._forces,
                                    physicsClientId=self.client)

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            p.stepSimulation(physicsClientId=self.client)


@contextmanager
def world(robot: Robot, gui: bool = False, with_objects: bool = True):
    w = World(robot, gui=gui, with_objects=with_objects)
    try:
        yield w
    finally:
        w.close()

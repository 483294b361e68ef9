"""Pose goals: the hand's final orientation, whole (goal_orientation) or in part (goal_axis, yaw free), met
by the projection with the goal position, via points, joint limits and obstacles; checked with PyBullet's
FK of the URDF (independent of the planner's kinematics); bad input refused by field."""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest

from atp.constants import GOAL_TOLERANCE_M, PAPER_GOAL_M
from atp.errors import InfeasibleConstraintsError, InvalidArgumentError
from atp.kernels import chain as chain_kernels
from atp.plan.constraints import (AXIS_TOLERANCE_RAD, ORIENTATION_TOLERANCE_RAD, Constraints, GoalAxis,
                                  GoalOrientation, ViaPoint)
from atp.plan.obstacles import Obstacle
from atp.plan.planner import Planner, PlanRequest
from atp.robot.ik import reach_batch
from atp.robot.spheres import arm_spheres
from atp.robot.orientation import (HandOrientation, axis_error, matrix_quaternion, orientation_error,
                                   quaternion_matrix, rotation_angle, rpy_rotation)
from atp.store import load_model
from atp_sim.world import World

FK_AGREEMENT_M = 1e-9          # ours against PyBullet's FK of the same URDF
FK_AGREEMENT_RAD = 1e-6
LINEARISATION_REL = 2e-2       # the rows' first-order prediction of a small step near the target, relative


@pytest.fixture(scope="module")
def planner():
    return Planner(load_model("model_store", "lwr4-grasp"))


@pytest.fixture(scope="module")
def bullet(planner):
    with World(planner.robot, with_objects=False) as w:
        yield w


def turned(rot: np.ndarray, axis, degrees: float) -> np.ndarray:
    """rot (3, 3) turned about the base-frame axis (3,) by degrees."""
    k = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    a = np.radians(degrees)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return (np.eye(3) + np.sin(a) * kx + (1 - np.cos(a)) * kx @ kx) @ rot


def bullet_pose(world: World, q) -> tuple[np.ndarray, np.ndarray]:
    world.set_joints(q)
    return world.ee_pose()


def decoded_end(planner, goal, c):
    free = planner.plan_batch([PlanRequest(goal=goal, c=c)])[0]
    return free, planner.robot.fk_pose(free.positions[-1])[:3, :3]


# --- the rotation math ---------------------------------------------------------------------------------
def test_quaternions_and_rpy_as_pybullet_has_them(rng):
    for _ in range(20):
        q = rng.normal(size=4)
        ours = quaternion_matrix(q * 3.0)                       # normalised
        theirs = np.array(p.getMatrixFromQuaternion((q / np.linalg.norm(q)).tolist())).reshape(3, 3)
        np.testing.assert_allclose(ours, theirs, atol=1e-12)
        back = matrix_quaternion(ours)
        assert rotation_angle(quaternion_matrix(back), ours) < 1e-7
        rpy = rng.uniform(-np.pi, np.pi, 3)
        theirs = np.array(p.getMatrixFromQuaternion(p.getQuaternionFromEuler(rpy.tolist()))).reshape(3, 3)
        np.testing.assert_allclose(rpy_rotation(rpy), theirs, atol=1e-12)


def test_errors_of_both_kinds(rng):
    r = quaternion_matrix(rng.normal(size=4))
    t = turned(r, [0.2, -1, 0.5], 20)
    e = orientation_error(r, t)
    assert np.linalg.norm(e) == pytest.approx(np.radians(20), abs=1e-12)
    assert rotation_angle(turned(r, e, np.degrees(np.linalg.norm(e))), t) < 1e-9
    flipped = turned(r, [0, 0, 1], 180)                        # at pi the axis comes from the symmetric part
    assert np.linalg.norm(orientation_error(r, flipped)) == pytest.approx(np.pi, abs=1e-6)
    axis = np.array([0, 0, 1.0])
    direction = turned(np.eye(3), np.cross(r @ axis, [1.0, 0, 0]), 30) @ (r @ axis)   # 30 deg off, about a normal
    angle, e, basis = axis_error(r, axis, direction)
    assert angle == pytest.approx(np.radians(30), abs=1e-12) and abs(e @ (r @ axis)) < 1e-12
    np.testing.assert_allclose(basis @ basis.T, np.eye(2), atol=1e-12)
    np.testing.assert_allclose(basis @ (r @ axis), 0, atol=1e-12)
    assert axis_error(r, axis, r @ axis)[0] == pytest.approx(0.0, abs=1e-7)


@pytest.mark.parametrize("kind", ["whole", "axis"])
def test_rows_predict_a_small_step(planner, rng, kind):
    """The linearised rows of either kind against the change of the error a small joint step makes, near
    the target (the rows are the error's Jacobian at a zero error; away from it, to first order in the error:
    Gauss-Newton's quadratic convergence needs no more)."""
    robot = planner.robot
    q = robot.home + rng.normal(0, 0.3, robot.dof)
    pose, jac = robot.fk_and_jacobian(q[None])
    rot = pose[0, :3, :3]
    near = 0.05                                                 # degrees from the target
    target = (HandOrientation(1e-3, rotation=turned(rot, [1, 1, 0], near)) if kind == "whole" else
              HandOrientation(1e-2, axis=np.array([0, 0, 1.0]), direction=turned(rot, [1, 1, 0], near) @ [0, 0, 1.0]))
    w, r0, _ = target.linearised(rot, jac[0, 3:])
    dq = rng.normal(0, 1e-4, robot.dof)
    w1, r1, _ = target.linearised(robot.fk_pose(q + dq)[:3, :3], robot.jacobian((q + dq)[None])[0, 3:])
    if kind == "axis":     # the next residual is in the basis of its own axis: compare the angles' change
        _, e0, b0 = axis_error(rot, target.axis, target.direction)
        _, e1, _ = axis_error(robot.fk_pose(q + dq)[:3, :3], target.axis, target.direction)
        assert np.linalg.norm((b0 @ e0 - w @ dq) - b0 @ e1) < LINEARISATION_REL * np.linalg.norm(w @ dq) + 1e-9
    else:
        assert np.linalg.norm((r0 - w @ dq) - r1) < LINEARISATION_REL * np.linalg.norm(w @ dq) + 1e-9


def test_the_compiled_axis_ik_reaches_the_axis(planner, rng):
    robot = planner.robot
    _, rot = decoded_end(planner, PAPER_GOAL_M, 1)
    direction = turned(rot, [1, 0, 0], 25) @ [0, 0, 1.0]
    target = HandOrientation(1e-6, axis=np.array([0, 0, 1.0]), direction=direction)
    seeds = robot.home + rng.normal(0, 0.5, (32, robot.dof))
    q = reach_batch(robot, np.asarray(PAPER_GOAL_M), target, seeds, robot.lower, robot.upper)
    assert len(q) >= 8
    poses = robot.fk_pose(q)
    np.testing.assert_allclose(poses[:, :3, 3], np.broadcast_to(PAPER_GOAL_M, (len(q), 3)), atol=1e-6)
    assert max(target.error_rad(r) for r in poses[:, :3, :3]) < 1e-6
    yaws = [np.arctan2(r[1, 0], r[0, 0]) for r in poses[:, :3, :3]]
    assert np.ptp(yaws) > 0.1                                  # the yaw is free: the seeds spread it


# --- plans -----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("degrees", [5, 15, 30])
def test_whole_orientation_goals_are_met(planner, bullet, rng, degrees):
    for c in (0, 1):
        free, rot = decoded_end(planner, PAPER_GOAL_M, c)
        target = turned(rot, rng.normal(size=3), degrees)
        cons = Constraints(goal_orientation=GoalOrientation(tuple(map(tuple, target))))
        plan = planner.plan_batch([PlanRequest(goal=PAPER_GOAL_M, c=c, constraints=cons)])[0]
        assert not isinstance(plan, Exception), plan
        pos, brot = bullet_pose(bullet, plan.positions[-1])
        assert np.linalg.norm(pos - PAPER_GOAL_M) < GOAL_TOLERANCE_M
        assert rotation_angle(brot, target) < ORIENTATION_TOLERANCE_RAD
        assert plan.goal_orientation_error_rad == pytest.approx(rotation_angle(brot, target), abs=FK_AGREEMENT_RAD)
        assert plan.raw_goal_orientation_error_rad > np.radians(degrees) / 3
        assert planner.robot.within_limits(plan.positions).all()
        np.testing.assert_allclose(plan.positions[0], planner.home, atol=1e-12)


def test_the_motion_bends_smoothly_to_the_new_orientation(planner):
    """No jump at the end: the largest step between waypoints stays that of the orientation-free plan."""
    free, rot = decoded_end(planner, PAPER_GOAL_M, 1)
    cons = Constraints(goal_orientation=GoalOrientation(tuple(map(tuple, turned(rot, [0, 0, 1], 25)))))
    plan = planner.plan_batch([PlanRequest(goal=PAPER_GOAL_M, c=1, constraints=cons)])[0]
    step = lambda x: np.abs(np.diff(x, axis=0)).max()       # noqa: E731
    assert step(plan.positions) < 1.5 * step(free.positions)
    last = np.abs(plan.positions[-1] - plan.positions[-2]).max()
    assert last < 1.5 * np.abs(free.positions[-1] - free.positions[-2]).max() + 0.01


def test_axis_goals_leave_the_yaw_free(planner, bullet):
    free, rot = decoded_end(planner, PAPER_GOAL_M, 0)
    down = np.array([0.0, 0.0, -1.0])                         # a top grasp: the hand's z axis straight down
    cons = Constraints(goal_axis=GoalAxis((0.0, 0.0, 1.0), tuple(down)))
    plan = planner.plan_batch([PlanRequest(goal=PAPER_GOAL_M, c=0, constraints=cons)])[0]
    assert not isinstance(plan, Exception), plan
    pos, brot = bullet_pose(bullet, plan.positions[-1])
    angle = np.arccos(np.clip(brot[:, 2] @ down, -1, 1))
    assert np.linalg.norm(pos - PAPER_GOAL_M) < GOAL_TOLERANCE_M and angle < AXIS_TOLERANCE_RAD
    assert plan.goal_orientation_error_rad == pytest.approx(angle, abs=FK_AGREEMENT_RAD)
    # the yaw is left as the decoder had it, not forced to some fixed one: the least turn
    yaw = lambda r: np.arctan2(r[1, 0], r[0, 0])             # noqa: E731
    whole = GoalOrientation(tuple(map(tuple, HandOrientation(1e-3, axis=np.array([0, 0, 1.0]),
                                                             direction=down).aligned(rot))))
    assert abs(np.angle(np.exp(1j * (yaw(brot) - yaw(whole.matrix))))) < 0.2


def test_with_via_points_and_obstacles(planner, bullet):
    free, rot = decoded_end(planner, PAPER_GOAL_M, 1)
    target = turned(rot, [1, 0, 0], 10)
    mid = planner.robot.fk(free.positions[25])
    via = ViaPoint(phase=0.5, position=tuple(mid + [0.0, 0.03, 0.02]))
    cons = Constraints(goal_orientation=GoalOrientation(tuple(map(tuple, target))), via_points=(via,))
    plan = planner.plan_batch([PlanRequest(goal=PAPER_GOAL_M, c=1, constraints=cons)])[0]
    assert not isinstance(plan, Exception), plan
    assert plan.goal_orientation_error_rad < ORIENTATION_TOLERANCE_RAD and plan.via_errors[0] < 1e-4
    # a ball at the elbow mid-motion (at the hand's mid-path the forearm would cross it at the end, whatever
    # the elbow does, with the hand's pose fixed)
    arm = arm_spheres(planner.robot)
    at_mid = arm.world_centers(planner.robot.chain.joint_transforms(free.positions[25][None]))[0]
    at_start = arm.world_centers(planner.robot.chain.joint_transforms(free.positions[:1]))[0]
    clear = [k for k in range(arm.count) if np.min(np.linalg.norm(at_start - at_mid[k], axis=1) - arm.radii) > 0.1]
    ball = Obstacle("sphere", tuple(at_mid[clear[0]] + [0.02, -0.01, 0.015]), radius=0.04, name="ball")
    cons = Constraints(goal_orientation=GoalOrientation(tuple(map(tuple, target))), obstacles=(ball,))
    plan = planner.plan_batch([PlanRequest(goal=PAPER_GOAL_M, c=1, constraints=cons)])[0]
    assert not isinstance(plan, Exception), plan
    _, brot = bullet_pose(bullet, plan.positions[-1])
    assert rotation_angle(brot, target) < ORIENTATION_TOLERANCE_RAD and plan.min_clearance_m >= 0.01


def test_a_z_sweep_keeps_the_grasp(planner):
    """The paper's limitation: with the orientation fixed, z1 moves the path and not the hand."""
    free, rot = decoded_end(planner, PAPER_GOAL_M, 1)
    cons = Constraints(goal_orientation=GoalOrientation(tuple(map(tuple, rot))))
    reqs = [PlanRequest(goal=PAPER_GOAL_M, c=1, z=(0.0, v, 0.0, 0.0, 0.0), constraints=cons)
            for v in np.linspace(-2, 2, 5)]
    plans = planner.plan_batch(reqs)
    assert all(not isinstance(x, Exception) and x.goal_orientation_error_rad < ORIENTATION_TOLERANCE_RAD for x in plans)
    mid = planner.robot.fk(np.stack([x.positions[25] for x in plans]))
    assert np.linalg.norm(mid[:, None] - mid[None], axis=-1).max() > 0.02


def test_a_pose_out_of_reach_is_refused_by_field(planner):
    """The hand pointing back at the arm at a goal low and far in front: no posture within the limits takes
    it (IK from 512 seeds uniform over the joint range finds none); the refusal names the field and the
    best angle reached."""
    goal = np.array([0.0, -0.75, 0.0])
    back = HandOrientation(1e-3, axis=np.array([0, 0, 1.0]), direction=np.array([0, 1.0, 0]))
    robot = planner.robot
    seeds = np.random.default_rng(1).uniform(robot.lower, robot.upper, (512, robot.dof))
    assert len(reach_batch(robot, goal, back, seeds, robot.lower, robot.upper)) == 0
    cons = Constraints(goal_axis=GoalAxis((0.0, 0.0, 1.0), (0.0, 1.0, 0.0), 0.01))
    res = planner.plan_batch([PlanRequest(goal=tuple(goal), c=0, constraints=cons)])[0]
    assert isinstance(res, InfeasibleConstraintsError), res
    assert res.field == "constraints.goal_axis" and "rad" in res.message


@pytest.mark.parametrize("make, field", [
    (lambda: GoalOrientation.from_quaternion([0, 0, 0, 0]), "constraints.goal_orientation.quaternion"),
    (lambda: GoalOrientation.from_quaternion([0, 0, 1]), "constraints.goal_orientation.quaternion"),
    (lambda: GoalOrientation.from_rpy([0, float("nan"), 0]), "constraints.goal_orientation.rpy"),
    (lambda: GoalOrientation(((1, 0, 0), (0, 1, 0), (0, 0, 1)), -0.1), "constraints.goal_orientation.tolerance_rad"),
    (lambda: GoalAxis((0, 0, 0), (0, 0, 1)), "constraints.goal_axis.axis"),
    (lambda: GoalAxis((0, 0, 1), (0, 0, 0)), "constraints.goal_axis.direction"),
    (lambda: GoalAxis((0, 0, 1), (0, 0, 1), 0.0), "constraints.goal_axis.tolerance_rad"),
    (lambda: Constraints(goal_orientation=GoalOrientation.from_rpy([0, 0, 0]), goal_axis=GoalAxis((0, 0, 1), (1, 0, 0))),
     "constraints.goal_axis"),
    (lambda: Constraints(hold_orientation=True, goal_axis=GoalAxis((0, 0, 1), (1, 0, 0))),
     "constraints.hold_orientation"),
])
def test_bad_orientations_are_refused_by_field(make, field):
    with pytest.raises(InvalidArgumentError) as e:
        make()
    assert e.value.field == field


def test_the_compiled_pose_projection_matches_the_rows(planner):
    """chain.pose_projection's step is the damped least-squares step of the same rows as
    HandOrientation.linearised (one iteration, both kinds)."""
    robot = planner.robot
    free, rot = decoded_end(planner, PAPER_GOAL_M, 1)
    ramp = np.linspace(0.0, 1.0, len(free.positions)) ** 2
    for target in (HandOrientation(1e-3, rotation=turned(rot, [0, 1, 0], 5)),
                   HandOrientation(1e-2, axis=np.array([0, 0, 1.0]), direction=turned(rot, [0, 1, 0], 5) @ [0, 0, 1])):
        mode, t = target.kernel_target()
        xi = free.positions.copy()
        chain = robot.chain
        chain_kernels.pose_projection(xi, np.asarray(PAPER_GOAL_M), t, mode, ramp, 0.0, 0.0, 1, 1e-4, 10.0,
                                      chain._base, chain._sin_part, chain._cos_part, chain.axes, chain.tail)
        pose, jac = robot.fk_and_jacobian(free.positions[-1][None])
        w, r, _ = target.linearised(pose[0, :3, :3], jac[0, 3:])
        rows = np.concatenate([jac[0, :3], w])
        resid = np.concatenate([PAPER_GOAL_M - pose[0, :3, 3], r])
        dq = rows.T @ np.linalg.solve(rows @ rows.T + 1e-8 * np.eye(len(rows)), resid)
        np.testing.assert_allclose(xi - free.positions, ramp[:, None] * dq[None], atol=1e-12)

"""Projection onto the constraint set (issue 5): goal to 0.1 mm over the workspace box for every code,
joint limits, via points, start configurations, typed failures, batch = loop, and the update's
Jacobian algebra against finite differences."""

import numpy as np
import pytest
import torch

from atp.constants import GOAL_TOLERANCE_M, PAPER_GOAL_M, PAPER_WORKSPACE_BOX_M
from atp.errors import InfeasibleConstraintsError, InvalidArgumentError, UnreachableGoalError
from atp.metric import smoothness_cost
from atp.metric import metric
from atp.plan.avoidance import avoid_obstacles
from atp.plan.obstacles import Obstacle
from atp.plan.constraints import Constraints, ProjectionConfig, ViaPoint, apply_start
from atp.plan.projection import AVOIDANCE_REFINE_FACTOR, REFINE_FACTOR, _solve_rows, project, project_one
from atp.store import load_model

GOALS_PER_CODE = 100
SUCCESS_SHARE = 0.99
# A goal-only projection adds a linear ramp, which has no second differences except at the last
# waypoint; limits and via points bend more. Stated bounds on the growth of the smoothness cost:
SMOOTHNESS_GROWTH_GOAL_ONLY = 1.5
SMOOTHNESS_GROWTH_VIA = 25.0


@pytest.fixture(scope="module")
def bundled():
    return load_model("model_store", "lwr4-grasp")


def _decode(model, goals, code, z):
    c = torch.nn.functional.one_hot(torch.full((len(goals),), code), model.config.latent_discrete).float()
    return model.decode(torch.as_tensor(goals, dtype=torch.float32), c,
                        torch.as_tensor(z, dtype=torch.float32)).double().numpy()


def test_goal_within_tolerance_over_workspace_every_code(bundled):
    robot, model = bundled.robot, bundled.model
    rng = np.random.default_rng(7)
    box = np.array(PAPER_WORKSPACE_BOX_M)
    total, ok = 0, 0
    for code in range(model.config.latent_discrete):
        goals = rng.uniform(box[:, 0], box[:, 1], size=(GOALS_PER_CODE, 3))
        z = rng.standard_normal((GOALS_PER_CODE, model.config.latent_continuous))
        xi = _decode(model, goals, code, z)
        res = project(robot, xi, goals)
        for r, x0, g in zip(res, xi, goals):
            total += 1
            measured = np.linalg.norm(robot.fk(r.positions[-1]) - g)
            assert r.goal_error_m == pytest.approx(measured, abs=1e-12)
            assert r.raw_goal_error_m == pytest.approx(np.linalg.norm(robot.fk(x0[-1]) - g), abs=1e-12)
            ok += measured < GOAL_TOLERANCE_M and r.converged
            assert r.limits_ok and robot.within_limits(r.positions).all()
            np.testing.assert_array_equal(r.positions[0], x0[0])
            assert smoothness_cost(r.positions) <= SMOOTHNESS_GROWTH_GOAL_ONLY * smoothness_cost(x0)
    assert ok / total >= SUCCESS_SHARE, f"{ok}/{total} within {GOAL_TOLERANCE_M} m"


def test_joint_limits_are_removed_smoothly(lwr4):
    # A smooth trajectory that overshoots joint 2's upper limit in the middle.
    t = np.linspace(0, 1, 50)
    xi = np.tile(lwr4.home, (50, 1))
    xi[:, 1] = lwr4.home[1] + (lwr4.upper[1] + 0.3 - lwr4.home[1]) * np.sin(np.pi * t)
    goal = lwr4.fk(xi[-1])
    res = project_one(lwr4, xi, goal)
    assert lwr4.within_limits(res.positions).all()
    assert res.positions[:, 1].max() <= lwr4.upper[1]
    assert res.goal_error_m < GOAL_TOLERANCE_M
    # Covariant, not clipped: the hump is lowered as a whole and keeps its curvature; clipping would
    # leave a plateau with corners (5x the curvature here).
    second = np.abs(np.diff(res.positions[:, 1], 2)).max()
    clipped = np.abs(np.diff(np.clip(xi[:, 1], lwr4.lower[1], lwr4.upper[1]), 2)).max()
    assert second <= 1.1 * np.abs(np.diff(xi[:, 1], 2)).max()
    assert second < 0.3 * clipped


def test_via_points_joint_and_position(bundled):
    robot, model = bundled.robot, bundled.model
    goal = np.array(PAPER_GOAL_M)
    xi = _decode(model, goal[None], 0, np.zeros((1, 5)))[0]
    q_mid = xi[20] + 0.05
    p_mid = robot.fk(xi[35]) + np.array([0.03, 0.02, -0.02])
    cons = Constraints(via_points=(ViaPoint(index=20, joints=tuple(q_mid), tolerance=1e-4),
                                   ViaPoint(phase=35 / 49, position=tuple(p_mid), tolerance=1e-4)))
    res = project_one(robot, xi, goal, cons)
    assert np.abs(res.positions[20] - q_mid).max() < 1e-4
    assert np.linalg.norm(robot.fk(res.positions[35]) - p_mid) < 1e-4
    assert res.goal_error_m < GOAL_TOLERANCE_M
    assert len(res.via_errors) == 2 and max(res.via_errors) < 1e-4
    assert res.raw_via_errors[0] > 0.04
    np.testing.assert_array_equal(res.positions[0], xi[0])
    assert smoothness_cost(res.positions) <= SMOOTHNESS_GROWTH_VIA * smoothness_cost(xi)


def test_start_configuration_is_spread_smoothly(bundled):
    robot, model = bundled.robot, bundled.model
    goal = np.array(PAPER_GOAL_M)
    xi = _decode(model, goal[None], 1, np.zeros((1, 5)))[0]
    start = xi[0] + np.array([0.1, -0.05, 0.08, 0.05, -0.1, 0.05, 0.2])
    res = project_one(robot, xi, goal, Constraints(start=tuple(start)))
    np.testing.assert_allclose(res.positions[0], start, atol=1e-12)
    assert res.goal_error_m < GOAL_TOLERANCE_M
    moved = apply_start(xi[None], start[None])[0]
    np.testing.assert_allclose(moved[-1], xi[-1], atol=1e-12)
    assert smoothness_cost(res.positions) <= SMOOTHNESS_GROWTH_GOAL_ONLY * smoothness_cost(xi) + 1e-3


def test_hold_orientation(bundled):
    robot, model = bundled.robot, bundled.model
    goal = np.array(PAPER_GOAL_M) + np.array([0.05, 0.03, 0.05])
    xi = _decode(model, goal[None], 2, np.zeros((1, 5)))[0]
    res = project_one(robot, xi, goal, Constraints(hold_orientation=True))
    before = robot.fk_pose(xi[-1])[:3, :3]
    after = robot.fk_pose(res.positions[-1])[:3, :3]
    assert np.abs(before - after).max() < 2e-3
    assert res.goal_error_m < GOAL_TOLERANCE_M


def test_unreachable_goal_is_a_typed_error_with_best_distance(lwr4):
    demos = np.load("model_store/demos/paper_grasps_lwr4.npz")["positions"]
    with pytest.raises(UnreachableGoalError, match="best distance") as info:
        project_one(lwr4, demos[0], [0.0, -1.6, 0.3])
    assert info.value.best_distance_m > 0.3
    assert info.value.code == "unreachable_goal"


def test_contradictory_constraints_are_infeasible(lwr4):
    demos = np.load("model_store/demos/paper_grasps_lwr4.npz")["positions"]
    far = ViaPoint(index=48, position=(0.5, 0.5, 0.5))   # one waypoint before the goal, a metre away
    with pytest.raises(InfeasibleConstraintsError) as info:
        project_one(lwr4, demos[0], PAPER_GOAL_M, Constraints(via_points=(far,)))
    assert info.value.code == "infeasible_constraints"


def test_batch_equals_loop(bundled):
    robot, model = bundled.robot, bundled.model
    rng = np.random.default_rng(3)
    box = np.array(PAPER_WORKSPACE_BOX_M)
    goals = rng.uniform(box[:, 0], box[:, 1], size=(12, 3))
    xi = _decode(model, goals, 1, rng.standard_normal((12, 5)))
    cons = [Constraints() if i % 3 else Constraints(via_points=(ViaPoint(index=25, joints=tuple(xi[i, 25] + 0.02)),))
            for i in range(12)]
    batch = project(robot, xi, goals, cons)
    for i in range(12):
        single = project(robot, xi[i:i + 1], goals[i:i + 1], [cons[i]])[0]
        np.testing.assert_allclose(batch[i].positions, single.positions, atol=1e-12)
        assert batch[i].iterations == single.iterations


def test_update_is_the_smallest_m_norm_change():
    """_solve_rows against the closed form dxi = A^-1 C^T (C A^-1 C^T)^-1 r on a small problem, and
    the constraint it meets checked by finite differences."""
    t_count, dof = 8, 3
    rng = np.random.default_rng(0)
    kinv = metric(t_count).m_pinv
    rows_t = np.array([7, 7, 3])
    rows_w = rng.standard_normal((3, dof))
    resid = rng.standard_normal(3)
    step = _solve_rows(kinv, rows_t, rows_w, resid)
    # Constraint rows met (up to the damping).
    met = np.array([rows_w[a] @ step[rows_t[a]] for a in range(3)])
    np.testing.assert_allclose(met, resid, atol=1e-6)
    # Closed form over the flattened (T-1)*D free variables with A = K (x) I.
    k = np.linalg.inv(kinv[1:, 1:])
    a = np.kron(k, np.eye(dof))
    c = np.zeros((3, (t_count - 1) * dof))
    for i in range(3):
        c[i, (rows_t[i] - 1) * dof:(rows_t[i]) * dof] = rows_w[i]
    ainv = np.linalg.inv(a)
    ref = ainv @ c.T @ np.linalg.solve(c @ ainv @ c.T, resid)
    np.testing.assert_allclose(step[1:].ravel(), ref, atol=1e-6)
    np.testing.assert_array_equal(step[0], 0.0)
    # Any other change meeting the constraints has a larger M-norm.
    null = np.linalg.svd(c)[2][3:]
    other = ref + null.T @ rng.standard_normal(null.shape[0]) * 0.1
    assert other @ a @ other > ref @ a @ ref


def test_goal_step_matches_finite_difference_jacobian(lwr4):
    """One goal-only step moves the end effector by the commanded dx to first order (checks J)."""
    demos = np.load("model_store/demos/paper_grasps_lwr4.npz")["positions"]
    dx = np.array([1e-4, -2e-4, 1.5e-4])
    goal = lwr4.fk(demos[2, -1]) + dx
    res = project(lwr4, demos[2:3], goal[None], config=ProjectionConfig(max_iterations=1, goal_tolerance_m=1e-12))[0]
    moved = lwr4.fk(res.positions[-1]) - lwr4.fk(demos[2, -1])
    np.testing.assert_allclose(moved, dx, atol=1e-7)


def test_bad_inputs_are_typed(lwr4):
    demos = np.load("model_store/demos/paper_grasps_lwr4.npz")["positions"]
    with pytest.raises(InvalidArgumentError, match="xi"):
        project(lwr4, demos[:, :, :6], np.zeros((4, 3)))
    with pytest.raises(InvalidArgumentError, match="goal"):
        project(lwr4, demos, np.zeros((3, 3)))
    with pytest.raises(InvalidArgumentError, match="phase"):
        project_one(lwr4, demos[0], PAPER_GOAL_M, Constraints(via_points=(ViaPoint(phase=1.5, position=(0, 0, 0)),)))
    with pytest.raises(InvalidArgumentError, match="exactly one of joints or position"):
        project_one(lwr4, demos[0], PAPER_GOAL_M, Constraints(via_points=(ViaPoint(index=3),)))


def test_projection_before_the_avoidance_stops_earlier(lwr4):
    """With obstacles the goal projection hands over once within AVOIDANCE_REFINE_FACTOR of the tolerance
    (the avoidance takes the goal on); without, it refines to REFINE_FACTOR. Same trajectory, same goal, one
    item of each in one batch: the obstacle item stops two iterations earlier, both within their targets;
    the avoidance then leaves it as it was projected when its obstacle is far."""
    demos = np.load("model_store/demos/paper_grasps_lwr4.npz")["positions"]
    goal = lwr4.fk(demos[2, -1]) + np.array([0.03, 0.02, -0.01])   # 6e-12 m after 3 iterations, 2e-16 after 4
    far = Constraints(obstacles=(Obstacle("sphere", (1.5, 1.5, 1.5), radius=0.1),))
    free, with_obstacle = project(lwr4, np.stack([demos[2], demos[2]]), np.stack([goal, goal]), [Constraints(), far])
    assert free.goal_error_m < GOAL_TOLERANCE_M * REFINE_FACTOR
    assert with_obstacle.goal_error_m < GOAL_TOLERANCE_M * AVOIDANCE_REFINE_FACTOR
    assert with_obstacle.iterations == free.iterations - 2
    assert with_obstacle.goal_error_m == pytest.approx(np.linalg.norm(lwr4.fk(with_obstacle.positions[-1]) - goal),
                                                       abs=1e-15)
    avoided = avoid_obstacles(lwr4, with_obstacle.positions[None], goal[None], [far], [with_obstacle.vias],
                              ProjectionConfig())[0]
    assert avoided.error is None and avoided.start == "decoded" and avoided.min_clearance_m > 1.0
    np.testing.assert_array_equal(avoided.positions, with_obstacle.positions)

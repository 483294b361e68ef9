"""The obstacle model against PyBullet: every link's frame, the sphere cover of every link's collision
geometry (lwr4, iiwa, the Panda), the analytic signed distances; then the collision-free projection:
clear plans that still meet goal, limits, start, via points and held orientation, checked along the
motion in PyBullet against the URDF's geometry, and typed refusals."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pybullet as p
import pytest

from atp.robot.spheres import arm_spheres, cover_polytope
from atp.plan.avoidance import avoid_obstacles
from atp.plan.clearance import certified_clearance, interpolation
from atp.constants import GOAL_TOLERANCE_M, PAPER_GOAL_M
from atp.errors import InfeasibleConstraintsError, InvalidArgumentError, UnreachableGoalError
from atp.robot.kinematics import get_robot, link_placements, link_poses, resolve_robot
from atp.plan.obstacles import Obstacle, obstacle_from_dict, pack, signed_distance
from atp.plan.planner import Planner, PlanRequest
from atp.plan.constraints import Constraints, ProjectionConfig, ViaPoint
from atp.plan.projection import project
from atp.store import load_model
from atp.robot.urdf import chain_joints, read_urdf
from atp_sim.tasks import EXAMPLE_ARMS
from atp_sim.world import World

STORE = Path(__file__).resolve().parents[1] / "model_store"
# PyBullet reports distances to a URDF's collision shapes less its collision margin (measured on the
# lwr4's cylinders: exact distance - reported = 1.0 mm): our cover is compared with that slack.
PYBULLET_MARGIN_M = 1e-3
PROBE_RADIUS_M = 0.005
ROUNDING_M = 1e-6


def _robot(name):
    if name == "panda":
        arm = EXAMPLE_ARMS["panda"]
        return resolve_robot(str(arm.urdf_path()), ee_link=arm.ee_link, home=arm.home)
    return get_robot(name)


def _bullet(robot):
    cid = p.connect(p.DIRECT)
    body = p.loadURDF(str(robot.urdf_path), useFixedBase=True, physicsClientId=cid)
    links = {p.getBodyInfo(body, physicsClientId=cid)[0].decode(): -1}
    joints = {}
    for j in range(p.getNumJoints(body, physicsClientId=cid)):
        info = p.getJointInfo(body, j, physicsClientId=cid)
        links[info[12].decode()] = j
        joints[info[1].decode()] = j
    return cid, body, links, joints


def _set(cid, body, joints, names, q):
    for n, v in zip(names, q):
        p.resetJointState(body, joints[n], float(v), physicsClientId=cid)


@pytest.mark.parametrize("name", ["lwr4", "iiwa", "panda"])
def test_every_link_frame_matches_pybullet(name, rng):
    robot = _robot(name)
    desc = read_urdf(robot.urdf_path)
    placements = link_placements(desc, chain_joints(desc, robot.ee_link, robot.base_link))
    assert {pl.link for pl in placements} == set(desc.links)
    cid, body, links, joints = _bullet(robot)
    try:
        qs = rng.uniform(robot.lower, robot.upper, size=(8, robot.dof))
        ours = link_poses(robot.chain, placements, qs)
        for q, poses in zip(qs, ours):
            _set(cid, body, joints, robot.joint_names, q)
            for pl, pose in zip(placements, poses):
                if links[pl.link] < 0:
                    np.testing.assert_allclose(pose, np.eye(4), atol=1e-12)
                    continue
                st = p.getLinkState(body, links[pl.link], computeForwardKinematics=True, physicsClientId=cid)
                rot = np.array(p.getMatrixFromQuaternion(st[5])).reshape(3, 3)
                np.testing.assert_allclose(pose[:3, 3], st[4], atol=1e-6, err_msg=pl.link)
                np.testing.assert_allclose(pose[:3, :3], rot, atol=1e-6, err_msg=pl.link)
    finally:
        p.disconnect(cid)


def test_fingers_are_placed_over_their_travel():
    robot = _robot("panda")
    desc = read_urdf(robot.urdf_path)
    by_link = {pl.link: pl for pl in link_placements(desc, chain_joints(desc, robot.ee_link, robot.base_link))}
    finger = by_link["panda_leftfinger"]
    assert finger.via_off_chain == ("panda_finger_joint1",)
    # rest (0), lower (0) and upper (0.04 m) along the finger's axis
    travel = np.linalg.norm(finger.offsets[:, :3, 3] - finger.offsets[0, :3, 3], axis=1)
    assert travel.max() == pytest.approx(0.04, abs=1e-9)


def _probe(cid, radius):
    shape = p.createCollisionShape(p.GEOM_SPHERE, radius=radius, physicsClientId=cid)
    return p.createMultiBody(0, shape, physicsClientId=cid)


@pytest.mark.parametrize("name", ["lwr4", "iiwa", "panda"])
def test_spheres_cover_every_link_against_pybullet(name, rng):
    """For probe points around each link: the sphere model's distance is never more than PyBullet's
    distance to the link's URDF collision geometry (so the spheres are conservative), and a probe
    inside the geometry is inside a sphere. The Panda's fingers are probed closed, half and fully open."""
    robot = _robot(name)
    arm = arm_spheres(robot)
    cid, body, links, joints = _bullet(robot)
    probe = _probe(cid, PROBE_RADIUS_M)
    finger_joints = [j for n, j in joints.items() if "finger" in n]
    try:
        worst = {}
        for finger in ([0.0, 0.02, 0.04] if finger_joints else [None]):
            for j in finger_joints:
                p.resetJointState(body, j, finger, physicsClientId=cid)
            q = rng.uniform(robot.lower, robot.upper)
            _set(cid, body, joints, robot.joint_names, q)
            centers = arm.world_centers(robot.chain.joint_transforms(q[None]))[0]
            for link in sorted(set(arm.links)):
                mine = np.array([l == link for l in arm.links])
                lo, hi = p.getAABB(body, links[link], physicsClientId=cid)
                pts = rng.uniform(np.array(lo) - 0.04, np.array(hi) + 0.04, size=(150, 3))
                for x in pts:
                    p.resetBasePositionAndOrientation(probe, x.tolist(), [0, 0, 0, 1], physicsClientId=cid)
                    cps = p.getClosestPoints(probe, body, 0.5, -1, links[link], physicsClientId=cid)
                    if not cps:
                        continue
                    d_bullet = min(c[8] for c in cps) + PROBE_RADIUS_M
                    ours = float(np.min(np.linalg.norm(centers[mine] - x, axis=1) - arm.radii[mine]))
                    gap = ours - (max(d_bullet, 0.0) + PYBULLET_MARGIN_M)
                    worst[link] = max(worst.get(link, -np.inf), gap)
        every_link_with_geometry = {l for l, i in links.items()
                                    if p.getCollisionShapeData(body, i, physicsClientId=cid)}
        assert every_link_with_geometry <= set(worst), every_link_with_geometry - set(worst)
        assert max(worst.values()) <= 0.0, {k: round(v, 5) for k, v in worst.items() if v > 0}
    finally:
        p.disconnect(cid)


def test_cylinder_cover_is_exact_against_the_analytic_distance(rng):
    """No PyBullet margin here: the spheres of a cylinder (r 0.06, length 0.2) against its exact distance."""
    from atp.robot.spheres import _cylinder_prism

    r, length = 0.06, 0.2
    centers, radii = cover_polytope(_cylinder_prism(r, length))
    pts = rng.uniform([-0.15, -0.15, -0.2], [0.15, 0.15, 0.2], size=(4000, 3))
    qr = np.hypot(pts[:, 0], pts[:, 1]) - r
    qz = np.abs(pts[:, 2]) - length / 2
    exact = np.hypot(np.maximum(qr, 0), np.maximum(qz, 0)) + np.minimum(np.maximum(qr, qz), 0)
    ours = np.min(np.linalg.norm(pts[:, None] - centers[None], axis=2) - radii[None], axis=1)
    assert np.all(ours <= np.maximum(exact, 0.0) + ROUNDING_M)
    assert radii.max() < 1.12 * r          # the slab rule: at most sqrt(1.25) r, plus the prism's 2 %


OBSTACLES = [
    Obstacle("sphere", (0.1, -0.2, 0.3), radius=0.07),
    Obstacle("box", (0.0, 0.1, 0.2), half_extents=(0.1, 0.05, 0.2), rpy=(0.3, -0.5, 1.0)),
    Obstacle("cylinder", (-0.1, 0.0, 0.1), radius=0.05, height=0.3, rpy=(1.2, 0.2, -0.4)),
    Obstacle("box", (0.2, 0.2, 0.0), half_extents=(0.3, 0.02, 0.1)),
    Obstacle("cylinder", (0.3, -0.1, 0.2), radius=0.1, height=0.05),
]


def test_signed_distances_match_pybullet_outside(rng):
    cid = p.connect(p.DIRECT)
    try:
        world_bodies = []
        for o in OBSTACLES:
            kw = {"radius": o.radius} if o.shape != "box" else {"halfExtents": list(o.half_extents)}
            if o.shape == "cylinder":
                kw["height"] = o.height
            kind = {"sphere": p.GEOM_SPHERE, "box": p.GEOM_BOX, "cylinder": p.GEOM_CYLINDER}[o.shape]
            shape = p.createCollisionShape(kind, physicsClientId=cid, **kw)
            quat = p.getQuaternionFromEuler(list(o.rpy)) if o.rpy else [0, 0, 0, 1]
            world_bodies.append(p.createMultiBody(0, shape, basePosition=list(o.center), baseOrientation=quat,
                                                  physicsClientId=cid))
        probe = _probe(cid, PROBE_RADIUS_M)
        packed = pack(OBSTACLES)
        pts = rng.uniform(-0.5, 0.6, size=(300, 3))
        for k, body in enumerate(world_bodies):
            sd, _ = signed_distance(packed, pts, np.full(len(pts), k))
            for x, d in zip(pts, sd):
                p.resetBasePositionAndOrientation(probe, x.tolist(), [0, 0, 0, 1], physicsClientId=cid)
                cps = p.getClosestPoints(probe, body, 2.0, physicsClientId=cid)
                d_bullet = min(c[8] for c in cps) + PROBE_RADIUS_M
                if d_bullet > 0.01:
                    # PyBullet's primitive shapes come with its margin folded in: within a millimetre
                    assert d == pytest.approx(d_bullet, abs=PYBULLET_MARGIN_M + 1e-4), (OBSTACLES[k].shape, x)
    finally:
        p.disconnect(cid)


def test_signed_distance_inside_and_gradients(rng):
    packed = pack(OBSTACLES)
    # inside: the depth to the nearest face, known in closed form for an axis-aligned box
    box = Obstacle("box", (0.0, 0.0, 0.0), half_extents=(0.3, 0.2, 0.1))
    sd, g = signed_distance(pack([box]), np.array([[0.05, 0.02, 0.03]]), np.array([0]))
    assert sd[0] == pytest.approx(-0.07) and g[0] == pytest.approx([0, 0, 1])
    cyl = Obstacle("cylinder", (0.0, 0.0, 0.0), radius=0.1, height=1.0)
    sd, g = signed_distance(pack([cyl]), np.array([[0.06, 0.0, 0.2], [0.0, 0.0, 0.49]]), np.array([0, 0]))
    assert sd == pytest.approx([-0.04, -0.01]) and g[0] == pytest.approx([1, 0, 0]) and g[1] == pytest.approx([0, 0, 1])
    # gradients against finite differences, away from the distance field's ridges
    h = 1e-6
    pts = rng.uniform(-0.5, 0.6, size=(200, 3))
    for k in range(len(OBSTACLES)):
        idx = np.full(len(pts), k)
        sd, grad = signed_distance(packed, pts, idx)
        num = np.stack([(signed_distance(packed, pts + h * e, idx, False)[0] -
                         signed_distance(packed, pts - h * e, idx, False)[0]) / (2 * h) for e in np.eye(3)], axis=1)
        smooth = np.abs(np.linalg.norm(num, axis=1) - 1) < 1e-4
        assert smooth.mean() > 0.9
        np.testing.assert_allclose(grad[smooth], num[smooth], atol=1e-4)
        np.testing.assert_allclose(np.linalg.norm(grad, axis=1), 1.0, atol=1e-9)


@pytest.mark.parametrize("doc,field", [
    ({"shape": "sphere", "center": [0, 0, 0], "radius": 0}, "o.radius"),
    ({"shape": "sphere", "center": [0, 0, 0], "radius": -0.1}, "o.radius"),
    ({"shape": "box", "center": [0, 0, 0], "half_extents": [0.1, float("nan"), 0.1]}, "o.half_extents"),
    ({"shape": "box", "center": [0, 0, 0], "half_extents": [0.1, "0.2", 0.1]}, "o.half_extents.1"),
    ({"shape": "cone", "center": [0, 0, 0]}, "o.shape"),
    ({"shape": "cylinder", "center": [0, 0, 0], "radius": 0.1}, "o.height"),
    ({"shape": "sphere", "center": [0, 0], "radius": 0.1}, "o.center"),
    ({"shape": "sphere", "center": [0, 0, 0], "radius": 0.1, "colour": "red"}, "o.colour"),
])
def test_malformed_obstacles_are_refused_with_their_field(doc, field):
    with pytest.raises(InvalidArgumentError) as e:
        obstacle_from_dict(doc, "o")
    assert e.value.field.startswith(field), e.value.field


# --- the collision-free projection -------------------------------------------------------------------
@pytest.fixture(scope="module")
def planner():
    return Planner(load_model(STORE, "lwr4-grasp"))


def _free_plan(planner, goal=PAPER_GOAL_M, c=1):
    return planner.plan_batch([PlanRequest(goal=tuple(goal), c=c)])[0]


def _on_path(planner, positions, t, sphere, radius, offset=(0.02, -0.01, 0.015), name=None, away_from_start=True):
    """A sphere obstacle near the centre of the arm sphere `sphere` at waypoint t (plus offset: exactly on
    it the push direction is a matter of rounding); with
    away_from_start the first sphere from `sphere` on whose obstacle is clear of the start posture."""
    arm = arm_spheres(planner.robot)
    centers = arm.world_centers(planner.robot.chain.joint_transforms(positions[t][None]))[0]
    start = arm.world_centers(planner.robot.chain.joint_transforms(positions[:1]))[0]
    for k in list(range(sphere, arm.count)) + list(range(sphere)):
        c = centers[k] + np.asarray(offset)
        if not away_from_start or np.min(np.linalg.norm(start - c, axis=1) - arm.radii) > radius + 0.03:
            return Obstacle("sphere", tuple(c), radius=radius, name=name)
    raise AssertionError("no placement clear of the start")


def pybullet_min_distance(robot, positions, obstacles, per_interval: int = 8) -> float:
    """The arm's (URDF collision geometry) smallest distance to the obstacles along the motion, joint-
    space linear interpolation with per_interval samples between waypoints, by PyBullet."""
    with World(robot, with_objects=False) as w:
        w.set_scene(obstacles)
        qs = interpolation(len(positions), per_interval) @ positions
        best = np.inf
        for q in qs:
            w.set_joints(q)
            best = min(best, min(w.scene_distances(0.2).values()))
        return best


def test_plan_around_an_obstacle_on_the_path(planner):
    free = _free_plan(planner)
    ob = _on_path(planner, free.positions, 25, 12, 0.06, name="ball")
    assert pybullet_min_distance(planner.robot, free.positions, [ob]) < 0     # the free plan goes through it
    res = planner.plan_batch([PlanRequest(goal=PAPER_GOAL_M, c=1, constraints=Constraints(obstacles=(ob,)))])[0]
    assert not isinstance(res, Exception), res
    assert res.goal_error_m < GOAL_TOLERANCE_M
    assert res.min_clearance_m >= 0.01
    np.testing.assert_allclose(res.positions[0], planner.home, atol=1e-12)
    assert planner.robot.within_limits(res.positions).all()
    # checked on the URDF's geometry, between waypoints too: clear of the ball by at least the clearance
    # less the sampling of this check (8 per interval)
    assert pybullet_min_distance(planner.robot, res.positions, [ob]) > 0.005


def test_obstacles_with_via_point_and_held_orientation(planner):
    free = _free_plan(planner)
    # the obstacle on the upper arm's path, 19 cm from the via point (the hand must pass there)
    ob = _on_path(planner, free.positions, 30, 12, 0.05)
    via = ViaPoint(index=10, position=tuple(planner.robot.fk(free.positions[10])))
    cons = Constraints(obstacles=(ob,), via_points=(via,), hold_orientation=True, clearance_m=0.02)
    res = planner.plan_batch([PlanRequest(goal=PAPER_GOAL_M, c=1, constraints=cons)])[0]
    assert not isinstance(res, Exception), res
    assert res.goal_error_m < GOAL_TOLERANCE_M and res.via_errors[0] < 1e-3
    assert res.min_clearance_m >= 0.02
    # held: the decoded hand orientation, as without the obstacle
    without = planner.plan_batch([PlanRequest(goal=PAPER_GOAL_M, c=1, constraints=Constraints(
        via_points=(via,), hold_orientation=True))])[0]
    rot_free = planner.robot.fk_pose(without.positions[-1])[:3, :3]
    rot = planner.robot.fk_pose(res.positions[-1])[:3, :3]
    from atp.robot.orientation import orientation_error
    assert np.linalg.norm(orientation_error(rot, rot_free)) < 1e-3


def test_batch_equals_loop_and_obstacle_free_items_are_untouched(planner):
    free = _free_plan(planner)
    obs = [(_on_path(planner, free.positions, t, s, 0.05),) for t, s in ((20, 10), (30, 14), (25, 18))]
    reqs = [PlanRequest(goal=PAPER_GOAL_M, c=1, constraints=Constraints(obstacles=o)) for o in obs]
    reqs.append(PlanRequest(goal=PAPER_GOAL_M, c=1))
    batch = planner.plan_batch(reqs)
    for r, b in zip(reqs, batch):
        one = planner.plan_batch([r])[0]
        np.testing.assert_allclose(b.positions, one.positions, atol=1e-12)
    np.testing.assert_allclose(batch[-1].positions, free.positions, atol=1e-12)
    assert batch[-1].min_clearance_m is None


def test_goal_inside_an_obstacle_is_unreachable(planner):
    ob = Obstacle("box", (0.0, -0.7, 0.25), half_extents=(0.05, 0.05, 0.045), name="lid")
    res = planner.plan_batch([PlanRequest(goal=PAPER_GOAL_M, c=1, constraints=Constraints(obstacles=(ob,)))])[0]
    assert isinstance(res, UnreachableGoalError) and res.field == "goal" and "lid" in res.message


def test_start_in_collision_is_infeasible_naming_the_obstacle(planner):
    free = _free_plan(planner)
    ob = _on_path(planner, free.positions, 0, 14, 0.03, away_from_start=False)
    ob = Obstacle(ob.shape, ob.center, radius=ob.radius, field="constraints.obstacles.1")
    cons = Constraints(obstacles=(Obstacle("sphere", (2.0, 2.0, 2.0), radius=0.1), ob))
    res = planner.plan_batch([PlanRequest(goal=PAPER_GOAL_M, c=1, constraints=cons)])[0]
    assert isinstance(res, InfeasibleConstraintsError) and res.field == "constraints.obstacles.1"
    assert "start" in res.message


def test_no_way_around_is_infeasible_with_the_penetration_left(planner):
    # A wall across the whole reach between the start and the goal: no local path exists.
    wall = Obstacle("box", (0.0, -0.45, 0.5), half_extents=(1.5, 0.02, 0.45), name="wall",
                    field="constraints.obstacles.0")
    res = planner.plan_batch([PlanRequest(goal=PAPER_GOAL_M, c=1, constraints=Constraints(obstacles=(wall,)))])[0]
    assert isinstance(res, InfeasibleConstraintsError), res
    assert res.field == "constraints.obstacles.0" and res.best_distance_m > 0 and "wall" in res.message


def test_unprojected_plan_through_an_obstacle_is_refused(planner):
    free = _free_plan(planner)
    ob = _on_path(planner, free.positions, 25, 12, 0.06)
    res = planner.plan_batch([PlanRequest(goal=PAPER_GOAL_M, c=1, project=False,
                                          constraints=Constraints(obstacles=(ob,)))])[0]
    assert isinstance(res, InfeasibleConstraintsError) and res.field == "constraints.obstacles"


def test_certified_clearance_is_below_pybullet_along_the_motion(planner, rng):
    """The planner's reported clearance is a lower bound of the URDF geometry's distance (PyBullet, 8
    samples per interval), for random obstacles near the free plan."""
    free = _free_plan(planner)
    for _ in range(5):
        ob = _on_path(planner, free.positions, int(rng.integers(5, 45)), int(rng.integers(3, 26)), 0.04,
                      offset=rng.normal(0, 0.1, 3))
        ours, _ = certified_clearance(planner.robot, arm_spheres(planner.robot), free.positions[None], [[ob]],
                                      np.array([0.0]))
        bullet = pybullet_min_distance(planner.robot, free.positions, [ob])
        assert ours[0] <= bullet + PYBULLET_MARGIN_M


def test_the_stages_keep_the_goal_of_every_item(planner, lwr4):
    # The stages called one by one (as the planner and the benches call them): project, then avoid.
    free = _free_plan(planner)
    ob = _on_path(planner, free.positions, 25, 12, 0.05)
    xi = planner.decoder(np.array([PAPER_GOAL_M]), np.array([1]), np.zeros((1, 5)))
    cons = [Constraints(start=tuple(planner.home), obstacles=(ob,))]
    projected = project(planner.robot, xi, np.array([PAPER_GOAL_M]), cons, ProjectionConfig())
    assert projected[0].success
    out = avoid_obstacles(planner.robot, projected[0].positions[None], np.array([PAPER_GOAL_M]), cons,
                          [projected[0].vias], ProjectionConfig())
    assert out[0].error is None and out[0].min_clearance_m >= 0.01
    assert out[0].goal_error_m < GOAL_TOLERANCE_M
    np.testing.assert_allclose(out[0].positions[0], planner.home, atol=1e-12)


def test_avoid_obstacles_reports_typed_errors_per_item(planner):
    free = _free_plan(planner)
    cons = [Constraints(obstacles=(Obstacle("sphere", PAPER_GOAL_M, radius=0.02),)),
            Constraints(obstacles=(_on_path(planner, free.positions, 30, 14, 0.05),))]
    out = avoid_obstacles(planner.robot, np.stack([free.positions] * 2), np.array([PAPER_GOAL_M] * 2), cons,
                          [[], []], ProjectionConfig())
    assert isinstance(out[0].error, UnreachableGoalError)
    assert out[1].error is None and out[1].min_clearance_m >= 0.01


# --- other final postures and the sampling-based last resort (atp/plan/starts.py, atp/plan/sampling.py) -----------
def _elbow_ball_at_the_goal(planner, free, radius=0.05):
    """A ball on the upper arm at the final posture (the hand's goal 20+ cm away): the decoded motion ends
    inside it, the goal itself is clear."""
    return _on_path(planner, free.positions, len(free.positions) - 1, 12, radius, name="elbow")


def test_goal_postures_reach_the_goal_clear_and_apart(planner):
    from atp.plan.clearance import BatchObstacles
    from atp.plan.starts import GOAL_POSTURE_SEPARATION_RAD, goal_postures
    robot = planner.robot
    free = _free_plan(planner)
    ob = _elbow_ball_at_the_goal(planner, free)
    lo, hi = robot.lower + 1e-3, robot.upper - 1e-3
    q_end = free.positions[-1]
    ends = goal_postures(robot, arm_spheres(robot), BatchObstacles.of([[ob]]), 0, 0.01, q_end,
                         np.asarray(PAPER_GOAL_M), None, lo, hi)
    assert len(ends) >= 2
    np.testing.assert_allclose(robot.fk(ends), np.broadcast_to(PAPER_GOAL_M, (len(ends), 3)), atol=1e-5)
    assert ((ends >= lo) & (ends <= hi)).all()
    clear, _ = certified_clearance(robot, arm_spheres(robot), ends[:, None, :], [[ob]] * len(ends),
                                   np.full(len(ends), 0.01))
    assert (clear >= 0.01).all()
    dist = np.abs(ends - q_end).sum(axis=1)
    assert (np.diff(dist) >= 0).all()                      # nearest to the decoded final posture first
    gaps = np.abs(ends[:, None] - ends[None]).max(axis=2) + np.eye(len(ends)) * 10
    assert gaps.min() > GOAL_POSTURE_SEPARATION_RAD
    # the decoded final posture itself is not among them: it collides
    assert certified_clearance(robot, arm_spheres(robot), q_end[None, None], [[ob]], np.array([0.01]))[0][0] < 0.01


@pytest.mark.parametrize("settings, expected", [
    ({}, "decoded"), ({"HOLD_ITERATIONS": 0}, "other_final_posture"), ({"GOAL_POSTURE_AFTER": 0}, "decoded"),
    ({"GOAL_POSTURE_AFTER": 0, "HOLD_ITERATIONS": 0}, "other_final_posture")])
def test_a_blocked_final_posture_is_planned_clear(planner, monkeypatch, settings, expected):
    """As it is: the decoded motion bends around this one ball in its first iterations; a motion bent onto
    another final posture comes out clear one iteration sooner, while the decoded one, closing in (from
    -108 to -39 mm), gets that iteration (the hold) and is the plan. Without the hold the bent one is. The
    same with the other final postures made from the decoded motion itself."""
    import atp.plan.avoidance
    for name, value in settings.items():
        monkeypatch.setattr(atp.plan.avoidance, name, value)
    free = _free_plan(planner)
    ob = _elbow_ball_at_the_goal(planner, free)
    assert pybullet_min_distance(planner.robot, free.positions[-1:], [ob]) < 0      # the decoded end collides
    res = planner.plan_batch([PlanRequest(goal=PAPER_GOAL_M, c=1, constraints=Constraints(obstacles=(ob,)))])[0]
    assert not isinstance(res, Exception), res
    assert res.avoidance == expected
    assert res.goal_error_m < GOAL_TOLERANCE_M and res.min_clearance_m >= 0.01
    np.testing.assert_allclose(res.positions[0], planner.home, atol=1e-12)
    assert planner.robot.within_limits(res.positions).all()
    assert pybullet_min_distance(planner.robot, res.positions, [ob]) > 0.005


def test_rrt_connect_finds_a_certified_path_deterministically(planner):
    from atp.plan.clearance import subdivide
    from atp.plan.sampling import SceneCheck, goal_configurations, rrt_connect
    robot = planner.robot
    free = _free_plan(planner)
    obs = [_on_path(planner, free.positions, 25, 12, 0.06), _elbow_ball_at_the_goal(planner, free)]
    check = SceneCheck(robot, arm_spheres(robot), obs, 0.01, robot.lower + 1e-3, robot.upper - 1e-3)
    rng = np.random.default_rng(3)
    reached, goals = goal_configurations(robot, check, np.asarray(PAPER_GOAL_M), None,
                                         rng.uniform(check.lower, check.upper, size=(64, robot.dof)))
    assert len(goals) and len(goals) <= len(reached)
    np.testing.assert_allclose(robot.fk(goals), np.broadcast_to(PAPER_GOAL_M, (len(goals), 3)), atol=1e-6)
    assert not check.motion_free(free.positions)                 # the decoded motion goes through both
    paths = [rrt_connect(check, free.positions[0], goals, np.random.default_rng(7), max_extensions=2000)
             for _ in range(2)]
    assert paths[0] is not None
    np.testing.assert_array_equal(paths[0], paths[1])
    path = paths[0]
    np.testing.assert_allclose(path[0], free.positions[0])
    assert any(np.allclose(path[-1], g) for g in goals)
    assert check.motion_free(path)
    assert np.abs(np.diff(subdivide(path), axis=0)).max() <= 0.04 + 1e-12
    # and PyBullet agrees on the URDF's geometry along the certified polyline
    assert pybullet_min_distance(robot, subdivide(path), obs, per_interval=1) > 0.005


def test_rrt_connect_gives_up_when_the_start_is_walled_off(planner):
    from atp.plan.sampling import SceneCheck, rrt_connect
    robot = planner.robot
    free = _free_plan(planner)
    wall = Obstacle("box", (0.0, -0.45, 0.5), half_extents=(1.5, 0.02, 0.45))
    check = SceneCheck(robot, arm_spheres(robot), [wall], 0.01, robot.lower + 1e-3, robot.upper - 1e-3)
    goal_side = free.positions[-1:]
    assert rrt_connect(check, free.positions[0], goal_side, np.random.default_rng(0), max_extensions=60) is None


def test_sampled_start_is_a_clear_motion_from_the_start_to_the_goal(planner):
    from atp.plan.starts import sampled_start
    from atp.plan.sampling import SceneCheck
    robot = planner.robot
    free = _free_plan(planner)
    obs = [_on_path(planner, free.positions, 25, 12, 0.06), _elbow_ball_at_the_goal(planner, free)]
    lo, hi = robot.lower + 1e-3, robot.upper - 1e-3
    xi = sampled_start(robot, arm_spheres(robot), obs, 0.01, free.positions, np.asarray(PAPER_GOAL_M), None, lo, hi)
    assert xi is not None and xi.shape == free.positions.shape
    np.testing.assert_allclose(xi[0], free.positions[0])
    assert np.linalg.norm(robot.fk(xi[-1]) - PAPER_GOAL_M) < 1e-6
    assert SceneCheck(robot, arm_spheres(robot), obs, 0.01, lo, hi).motion_free(xi)


# --- the escalation of an item that would otherwise be refused (atp/plan/starts.py, escalated_start) --------
# bench_obstacles' scene 57 (seed 0): a ball next to the goal's arm postures and a box over the path; every
# track of the avoidance and the sampled last resort run out, only 199 of ~16000 IK solutions at the goal
# are clear (bench/results/obstacles_feasibility.json).
SCENE_57_GOAL = (0.15, -0.75, 0.05)
SCENE_57 = (
    Obstacle("sphere", (0.07834075677680304, -0.5819229338613539, 0.12276667679290164), radius=0.04457562917083718,
             name="o0", field="constraints.obstacles.0"),
    Obstacle("box", (0.032426728362026945, -0.42418645481526407, 0.3804287647106643),
             half_extents=(0.04854106795498367, 0.03985695870465409, 0.03990227052675074),
             rpy=(2.8333858592926706, 1.1459838776567137, -3.0981466093450014), name="o1",
             field="constraints.obstacles.1"),
)


def test_only_the_escalation_plans_a_hard_scene(planner, monkeypatch):
    import atp.plan.avoidance
    req = PlanRequest(goal=SCENE_57_GOAL, c=1, constraints=Constraints(obstacles=SCENE_57))
    with monkeypatch.context() as m:
        m.setattr(atp.plan.avoidance, "ESCALATION_IK_SEEDS", 0)
        without = planner.plan_batch([req])[0]
    assert isinstance(without, InfeasibleConstraintsError), without
    res = planner.plan_batch([req])[0]
    assert not isinstance(res, Exception), res
    assert res.avoidance == "sampled"
    assert res.goal_error_m < GOAL_TOLERANCE_M and res.min_clearance_m >= 0.01
    np.testing.assert_allclose(res.positions[0], planner.home, atol=1e-12)
    assert planner.robot.within_limits(res.positions).all()
    # the planner's certificate as returned, and PyBullet on the URDF's geometry between waypoints too
    clear, _ = certified_clearance(planner.robot, arm_spheres(planner.robot), res.positions[None], [list(SCENE_57)],
                                   np.array([0.01]))
    assert clear[0] >= 0.01
    assert pybullet_min_distance(planner.robot, res.positions, SCENE_57) > 0.005
    # deterministic: the same plan again
    np.testing.assert_array_equal(planner.plan_batch([req])[0].positions, res.positions)


def _shell(center, inner, wall, first=0):
    """Six boxes closing a cubic room of half size `inner` (m) around center: nothing outside reaches in."""
    out = []
    for axis in range(3):
        for sign in (-1, 1):
            c = np.array(center, dtype=float)
            c[axis] += sign * (inner + wall)
            half = [inner + 2 * wall] * 3
            half[axis] = wall
            k = first + len(out)
            out.append(Obstacle("box", tuple(c), half_extents=tuple(half), name=f"wall{k}",
                                field=f"constraints.obstacles.{k}"))
    return tuple(out)


def test_a_goal_no_posture_reaches_is_refused_saying_so(planner):
    from atp.plan.sampling import SceneCheck, goal_configurations
    robot = planner.robot
    goal = np.array([0.0, -0.65, 0.25])
    walls = _shell(goal, 0.06, 0.01)
    assert certified_clearance(robot, arm_spheres(robot), planner.home[None, None], [list(walls)],
                               np.array([0.01]))[0][0] >= 0.01                     # the start is clear
    res = planner.plan_batch([PlanRequest(goal=tuple(goal), c=1, constraints=Constraints(obstacles=walls))])[0]
    assert isinstance(res, InfeasibleConstraintsError), res
    assert res.code == "infeasible_constraints"
    assert "no collision-free posture of the arm with the hand at the goal among" in res.message
    n = int(res.message.split(" among ")[1].split()[0])
    assert n > 1000
    k = int(res.field.rsplit(".", 1)[1])
    assert res.field == walls[k].field and walls[k].label in res.message
    # the claim, independently: IK solutions at that goal exist, and none of them keeps the clearance
    check = SceneCheck(robot, arm_spheres(robot), list(walls), 0.01, robot.lower + 1e-3, robot.upper - 1e-3)
    reached, free = goal_configurations(robot, check, goal, None,
                                        np.random.default_rng(1).uniform(check.lower, check.upper, (256, robot.dof)))
    assert len(reached) > 100 and len(free) == 0


def test_place_by_clearance_keeps_the_vertices_and_the_certificate(planner):
    """A certified RRT path of scene 57 as T waypoints: placed by clearance it passes the planner's
    T-waypoint certificate (the swept margins of its steps), equally spaced it does not."""
    from atp.plan.sampling import SceneCheck, clear_goal_postures, place_by_clearance, resample, rrt_connect, shortcut
    robot = planner.robot
    t_count = planner.loaded.model.config.num_waypoints
    check = SceneCheck(robot, arm_spheres(robot), list(SCENE_57), 0.01, robot.lower + 1e-3, robot.upper - 1e-3)
    rng = np.random.default_rng(0)
    goals, solutions, blocking = clear_goal_postures(robot, check, np.asarray(SCENE_57_GOAL), None, rng, 4096, 1024, 8)
    assert len(goals) >= 1 and solutions > len(goals) and blocking.sum() == solutions - len(goals)
    path = rrt_connect(check, planner.home, goals, rng, max_extensions=3000)
    assert path is not None
    path = shortcut(check, path, rng, 40)
    assert check.motion_free(path)
    xi = place_by_clearance(check, path, t_count)
    assert xi.shape == (t_count, robot.dof)
    for v in path:
        assert np.abs(xi - v).max(axis=1).min() < 1e-12                    # every vertex is a waypoint
    assert check.trajectory_free(xi)
    assert not check.trajectory_free(resample(path, t_count))

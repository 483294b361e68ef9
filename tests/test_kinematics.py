"""Our kinematics against PyBullet's and pytorch-kinematics', and the Jacobian against finite differences."""

import numpy as np
import pybullet as p
import pytest
import torch

from atp.constants import FK_AGREEMENT_TOL_M, PAPER_GOAL_M
from atp.robot.ik import solve_ik
from atp.robot.kinematics import get_robot, resolve_robot
from atp_sim.tasks import EXAMPLE_ARMS
from atp.robot.builtin.lwr4_urdf import URDF_PATH, make_urdf

ROBOTS = ["lwr4", "iiwa"]
ARMS = sorted(EXAMPLE_ARMS)          # arms the project does not ship, from pybullet_data URDFs
# pytorch-kinematics turns a URDF's rpy into a quaternion in float32 (up to ~3e-7 m, rad on the iiwa,
# whose rpy are pi/2 to 9 digits); our chain is compiled from the URDF in float64.
PK_AGREEMENT_TOL = FK_AGREEMENT_TOL_M


def robot_named(name: str):
    """A built-in robot, or one of the example arms the project does not ship (from its URDF)."""
    if name in EXAMPLE_ARMS:
        spec = EXAMPLE_ARMS[name]
        return resolve_robot(str(spec.urdf_path()), ee_link=spec.ee_link, home=spec.home)
    return get_robot(name)


def _bullet(robot):
    """PyBullet's body of the robot's URDF: (client, body, the chain's joint indices, ee link index, every
    movable joint's index in PyBullet's order of degrees of freedom)."""
    cid = p.connect(p.DIRECT)
    body = p.loadURDF(str(robot.urdf_path), useFixedBase=True, physicsClientId=cid)
    idx, ee, movable = {}, None, []
    for j in range(p.getNumJoints(body, physicsClientId=cid)):
        info = p.getJointInfo(body, j, physicsClientId=cid)
        idx[info[1].decode()] = j
        if info[12].decode() == robot.ee_link:
            ee = j
        if info[2] != p.JOINT_FIXED:
            movable.append(j)
    return cid, body, [idx[n] for n in robot.joint_names], ee, movable


@pytest.mark.parametrize("name", ROBOTS + ARMS)
def test_fk_and_jacobian_match_pybullet(name, rng):
    robot = robot_named(name)
    cid, body, joints, ee, movable = _bullet(robot)
    cols = [movable.index(j) for j in joints]
    try:
        qs = rng.uniform(robot.lower, robot.upper, size=(20, robot.dof))
        ours_pose = robot.fk_pose(qs)
        ours_jac = robot.jacobian(qs)
        for q, pose, jac in zip(qs, ours_pose, ours_jac):
            for j, v in zip(joints, q):
                p.resetJointState(body, j, float(v), physicsClientId=cid)
            st = p.getLinkState(body, ee, computeForwardKinematics=True, physicsClientId=cid)
            np.testing.assert_allclose(pose[:3, 3], st[4], atol=FK_AGREEMENT_TOL_M)
            rot = np.array(p.getMatrixFromQuaternion(st[5])).reshape(3, 3)
            np.testing.assert_allclose(pose[:3, :3], rot, atol=1e-6)
            # The point is given in the link's URDF frame: [0, 0, 0] is the link frame origin (checked
            # on the iiwa, whose link 7 has its COM 2 cm off the frame).
            local = [0.0, 0.0, 0.0]
            all_q = [float(p.getJointState(body, j, physicsClientId=cid)[0]) for j in movable]
            zeros = [0.0] * len(movable)
            lin, ang = p.calculateJacobian(body, ee, local, all_q, zeros, zeros, physicsClientId=cid)
            # PyBullet's columns are every movable joint (a hand's fingers too): take the chain's.
            np.testing.assert_allclose(jac[:3], np.array(lin)[:, cols], atol=FK_AGREEMENT_TOL_M)
            np.testing.assert_allclose(jac[3:], np.array(ang)[:, cols], atol=1e-6)
    finally:
        p.disconnect(cid)


@pytest.mark.parametrize("name", ROBOTS + ARMS)
def test_compiled_chain_matches_pytorch_kinematics(name, rng):
    import re

    import pytorch_kinematics as pk

    robot = robot_named(name)
    qs = rng.uniform(robot.lower, robot.upper, size=(16, robot.dof))
    # pytorch-kinematics' parser refuses the xArm's <transmission> elements ('reduction' is not a
    # float), which is why atp parses URDFs itself; it gets the file without them.
    text = re.sub(r"<transmission.*?</transmission>", "", robot.urdf_path.read_text(), flags=re.S)
    chain = pk.build_serial_chain_from_urdf(text.encode(), robot.ee_link).to(dtype=torch.float64)
    ref_pose = chain.forward_kinematics(torch.tensor(qs)).get_matrix().numpy()
    ref_jac = chain.jacobian(torch.tensor(qs)).numpy()
    np.testing.assert_allclose(robot.fk_pose(qs), ref_pose, atol=PK_AGREEMENT_TOL)
    np.testing.assert_allclose(robot.jacobian(qs), ref_jac, atol=PK_AGREEMENT_TOL)


@pytest.mark.parametrize("name", ROBOTS + ARMS)
def test_jacobian_matches_finite_differences(name, rng):
    robot = robot_named(name)
    q = rng.uniform(robot.lower * 0.8, robot.upper * 0.8, size=robot.dof)
    h = 1e-6
    jac = robot.jacobian(q)[:3]
    fd = np.stack([(robot.fk(q + h * e) - robot.fk(q - h * e)) / (2 * h) for e in np.eye(robot.dof)], axis=1)
    np.testing.assert_allclose(jac, fd, atol=1e-8)


def test_batch_equals_loop(lwr4, rng):
    qs = rng.uniform(lwr4.lower, lwr4.upper, size=(3, 4, lwr4.dof))
    batched = lwr4.fk(qs)
    looped = np.array([[lwr4.fk(q) for q in row] for row in qs])
    np.testing.assert_allclose(batched, looped, atol=1e-14)
    assert batched.shape == (3, 4, 3)


def test_limits_and_published_kinematics(lwr4):
    np.testing.assert_allclose(np.degrees(lwr4.upper), [170, 120, 170, 120, 170, 120, 170])
    np.testing.assert_allclose(lwr4.lower, -lwr4.upper)
    assert np.all(lwr4.velocity_limits > 1.0) and np.all(lwr4.velocity_limits < 4.0)
    # Stretched straight up: base-to-shoulder + upper arm + forearm + wrist-to-flange.
    np.testing.assert_allclose(lwr4.fk(np.zeros(7)), [0, 0, 0.3105 + 0.40 + 0.39 + 0.078], atol=1e-12)


def test_committed_urdf_is_current():
    assert URDF_PATH.read_text() == make_urdf(), "run: python -m atp.robot.builtin.lwr4_urdf"


@pytest.mark.parametrize("name", ROBOTS)
def test_paper_goal_reachable_top_down(name):
    robot = get_robot(name)
    down = np.array([[1, 0, 0], [0, -1, 0], [0, 0, -1.0]])
    q, err = solve_ik(robot, np.array(PAPER_GOAL_M), down, robot.home)
    assert err < 1e-6
    assert robot.within_limits(q)


def test_wrong_shape_is_a_clear_error(lwr4):
    with pytest.raises(ValueError, match=r"expected \(\.\.\., 7\)"):
        lwr4.fk(np.zeros(6))


@pytest.mark.parametrize("name", ROBOTS)
def test_torch_fk_matches_and_its_gradient_is_the_jacobian(name, rng):
    from atp.robot.torch_kinematics import TorchChainFK

    robot = get_robot(name)
    fk = TorchChainFK(robot.chain, dtype=torch.float64)
    qs = rng.uniform(robot.lower, robot.upper, size=(6, robot.dof))
    q = torch.tensor(qs, requires_grad=True)
    pos = fk(q)
    np.testing.assert_allclose(pos.detach().numpy(), robot.fk(qs), atol=1e-12)
    grad = torch.autograd.grad(pos[:, 1].sum(), q)[0].numpy()
    np.testing.assert_allclose(grad, robot.jacobian(qs)[:, 1], atol=1e-10)

"""The batched IK is the single IK, item by item."""

import numpy as np

from atp.learn.demos import load_demonstrations
from atp.robot.ik import solve_ik, solve_ik_batch

from conftest import PAPER_DEMOS


def test_batch_ik_equals_single_ik(lwr4):
    demos = load_demonstrations(PAPER_DEMOS, lwr4).positions
    rng = np.random.default_rng(0)
    poses = lwr4.fk_pose(demos[1])
    idx = np.arange(5, 50, 5)
    targets = poses[idx, :3, 3] + rng.normal(0.0, 0.04, (len(idx), 3))
    rest = np.broadcast_to(lwr4.home, (len(idx), 7))
    for rot in (poses[idx, :3, :3], None):
        q, err_p, err_r = solve_ik_batch(lwr4, targets, rot, demos[1, idx], rest, max_iterations=120)
        for k, t in enumerate(idx):
            q1, _ = solve_ik(lwr4, targets[k], None if rot is None else rot[k], demos[1, t], q_rest=lwr4.home,
                             max_iterations=120)
            np.testing.assert_allclose(q[k], q1, atol=1e-12)
        np.testing.assert_allclose(err_p, np.linalg.norm(lwr4.fk(q) - targets, axis=1), atol=1e-15)
        assert np.all(lwr4.within_limits(q))

"""The compiled kernels (atp/kernels/collision.py, atp/kernels/chain.py) against the numpy formulas they
replace in the planning loop: the chain's transforms (CompiledChain), the signed distances
(atp.plan.obstacles.signed_distance), the near pairs (a brute force over every sphere-obstacle pair), the
pruned clearance check (the near pairs), the goal postures' pick (the numpy it replaced), the joint-limit
judgement and the packed obstacle table, the distance Jacobians and the cost gradient (finite
differences), the collision rows, the covariant update (the dense linear algebra written out), the goal
step and the IK (numpy FK); the kernels over threads (atp/kernels/parallel.py) against the serial ones."""

from __future__ import annotations

import numpy as np
import pytest

from atp.kernels import chain as chain_kernels
from atp.kernels import collision as kernels
from atp.robot.spheres import arm_spheres
from atp.plan.avoidance import _row_basis
from atp.plan.clearance import ARC_FACTOR, BatchObstacles, evaluate
from atp.robot.ik import reach_batch
from atp.robot.orientation import HandOrientation
from atp.plan.obstacles import Obstacle, pack, signed_distance
from atp.plan.constraints import limit_rows

EXACT = 1e-12          # m or rad: the same arithmetic in another order
FD_STEP = 1e-6         # rad or m: central differences
FD_TOL = 1e-6          # agreement of a derivative with its central difference


def _scene(rng, count, around=(0.0, -0.4, 0.5), spread=0.35):
    out = []
    for k in range(count):
        c = tuple(np.asarray(around) + rng.uniform(-spread, spread, 3))
        rpy = tuple(rng.uniform(-np.pi, np.pi, 3))
        shape = ("sphere", "box", "cylinder")[k % 3]
        if shape == "sphere":
            out.append(Obstacle("sphere", c, radius=float(rng.uniform(0.03, 0.1)), name=f"o{k}"))
        elif shape == "box":
            out.append(Obstacle("box", c, half_extents=tuple(rng.uniform(0.02, 0.1, 3)), rpy=rpy, name=f"o{k}"))
        else:
            out.append(Obstacle("cylinder", c, radius=float(rng.uniform(0.02, 0.08)),
                                height=float(rng.uniform(0.05, 0.2)), rpy=rpy, name=f"o{k}"))
    return out


def _on_path(robot, arm, xi, rng, count):
    """count obstacles centred on sphere centres of the motions xi (B, N, D): they collide."""
    centers = arm.world_centers(robot.chain.joint_transforms(xi.reshape(-1, robot.dof)))
    moving = np.flatnonzero(arm.joint >= 0)
    picks = [centers[rng.integers(len(centers)), rng.choice(moving)] for _ in range(count)]
    return [Obstacle("sphere", tuple(p), radius=0.04, name=f"p{k}") for k, p in enumerate(picks)]


def _trajectories(robot, rng, count, t_count=12):
    a = rng.uniform(robot.lower, robot.upper, (count, 1, robot.dof)) * 0.6
    b = rng.uniform(robot.lower, robot.upper, (count, 1, robot.dof)) * 0.6
    f = np.linspace(0.0, 1.0, t_count)[None, :, None]
    return a + f * (b - a)


def test_joint_transforms_match_the_numpy_chain(lwr4, rng):
    q = rng.uniform(lwr4.lower, lwr4.upper, (64, lwr4.dof))
    acc, origins, axes = chain_kernels.joint_transforms(q, lwr4.chain._base, lwr4.chain._sin_part,
                                                        lwr4.chain._cos_part, lwr4.chain.axes)
    ref = lwr4.chain.joint_transforms(q)
    _, ref_o, ref_a = lwr4.chain.frames_of(ref)
    assert np.abs(acc - ref).max() < EXACT
    assert np.abs(origins - ref_o).max() < EXACT and np.abs(axes - ref_a).max() < EXACT
    pos, jac = chain_kernels.ee_position_jacobian(acc, origins, axes, lwr4.chain.tail)
    assert np.abs(pos - lwr4.fk(q)).max() < EXACT
    assert np.abs(jac - lwr4.jacobian(q)[:, :3]).max() < EXACT


def test_signed_distances_match_the_numpy_reference(rng):
    obs = _scene(rng, 9)
    packed = pack(obs)
    # points inside, on and around every obstacle, on a cylinder's axis too
    pts = np.concatenate([np.asarray(o.center) + rng.normal(0, 0.08, (200, 3)) for o in obs]
                         + [np.asarray(obs[2].center)[None]])
    idx = np.concatenate([np.full(200, k) for k in range(len(obs))] + [np.array([2])])
    sd, grad = kernels.signed_distances(packed.table, pts, idx)
    ref_sd, ref_grad = signed_distance(packed, pts, idx)
    assert (ref_sd < 0).sum() > 100 and (ref_sd > 0).sum() > 100
    assert np.abs(sd - ref_sd).max() < EXACT
    assert np.abs(grad - ref_grad).max() < EXACT


def _brute_force(robot, arm, obs, clearance, xi):
    """Every (b, n, s, o) excess clearance of xi (B, N, D) by numpy: FK, centres, margins, signed_distance."""
    b, n_cfg, dof = xi.shape
    centers = arm.world_centers(robot.chain.joint_transforms(xi.reshape(-1, dof))).reshape(b, n_cfg, arm.count, 3)
    chord = np.linalg.norm(np.diff(centers, axis=1), axis=-1) * (ARC_FACTOR / 2)
    margin = np.zeros((b, n_cfg, arm.count))
    margin[:, :-1] = chord
    margin[:, 1:] = np.maximum(margin[:, 1:], chord)
    packed = pack(obs)
    e = np.empty((b, n_cfg, arm.count, len(obs)))
    for o in range(len(obs)):
        sd, _ = signed_distance(packed, centers.reshape(-1, 3), np.full(centers[..., 0].size, o), with_gradient=False)
        e[..., o] = sd.reshape(b, n_cfg, arm.count) - arm.radii - clearance - margin
    return e


@pytest.mark.parametrize("buffer_m", [0.0, 0.03])
def test_near_pairs_are_every_pair_within_the_buffer(lwr4, rng, buffer_m):
    arm = arm_spheres(lwr4)
    obs = _scene(rng, 7)
    xi = _trajectories(lwr4, rng, 6)
    clearance = 0.01
    c = evaluate(lwr4, arm, BatchObstacles.of([obs]), np.zeros(len(xi), dtype=int), np.full(len(xi), clearance), xi,
                 buffer_m=buffer_m)
    e = _brute_force(lwr4, arm, obs, clearance, xi)
    want = set(zip(*np.nonzero(e < buffer_m)))
    got = set(zip(c.b.tolist(), c.n.tolist(), c.s.tolist(), c.o.tolist()))
    assert len(want) > 20
    assert want <= got                                  # the broad phase loses none
    assert np.abs(c.e - e[c.b, c.n, c.s, c.o]).max() < EXACT
    for b in range(len(xi)):
        mine = c.b == b
        if mine.any():
            assert c.min_e[b] == c.e[mine].min() and c.worst[b] == c.o[mine][np.argmin(c.e[mine])]
            if e[b].min() < buffer_m:
                assert abs(c.min_e[b] - e[b].min()) < EXACT
        else:
            assert np.isinf(c.min_e[b]) and c.worst[b] == -1
            assert c.bound_e[b] <= e[b].min() + EXACT   # a lower bound of every e


@pytest.mark.parametrize("buffer_m", [0.0, 0.03])
def test_min_excess_is_near_pairs_without_the_pairs(lwr4, rng, buffer_m):
    """kernels.min_excess (checks and rankings) gives near_pairs' smallest e, its obstacle and, with nothing
    near, its lower bound, exactly, for trajectories of two items (one scene far away); with stop_below = 0
    it says which collide."""
    arm = arm_spheres(lwr4)
    xi = _trajectories(lwr4, rng, 8)
    obs = _on_path(lwr4, arm, xi[:3], rng, 3) + _scene(rng, 4)
    far = _scene(rng, 2, around=(5.0, 5.0, 5.0), spread=0.1)
    batch = BatchObstacles.of([obs, far])
    items = np.array([0, 0, 0, 0, 0, 0, 1, 1])
    clearance = np.linspace(0.0, 0.02, len(xi))
    c = evaluate(lwr4, arm, batch, items, clearance, xi, buffer_m=buffer_m)
    assert (c.min_e < 0).sum() >= 3 and np.isfinite(c.bound_e).sum() >= 2
    members, g_start, g_frame, g_local, g_radius = arm.groups
    ch = lwr4.chain

    def run(stop):
        return kernels.min_excess(xi, ch._base, ch._sin_part, ch._cos_part, ch.axes, arm.joint, arm.centers, arm.radii,
                                  members, g_start, g_frame, g_local, g_radius, batch.packed.table, batch.packed.bound,
                                  items * batch.per_item, batch.per_item, clearance, buffer_m, ARC_FACTOR / 2, stop)

    min_e, worst, bound_e = run(-np.inf)
    assert np.array_equal(min_e, c.min_e) and np.array_equal(worst, c.worst)
    assert np.array_equal(bound_e, c.bound_e, equal_nan=True)
    quick, _, _ = run(0.0)
    assert np.array_equal(quick < 0, c.min_e < 0)
    assert np.array_equal(quick[c.min_e >= 0], c.min_e[c.min_e >= 0])


def test_pick_postures_is_the_check_then_the_nearest_apart(lwr4, rng):
    """kernels.pick_postures (goal postures: clear ones, nearest first, at least the separation apart, at
    most count) against the numpy it replaced: the clearance of each posture alone by the brute force,
    a stable sort by the given distance, the greedy separation."""
    arm = arm_spheres(lwr4)
    q = rng.uniform(lwr4.lower, lwr4.upper, (60, lwr4.dof)) * 0.8
    obs = _on_path(lwr4, arm, q[:5, None, :], rng, 2)
    batch = BatchObstacles.of([obs])
    clearance, separation = 0.01, 0.4
    l1 = np.round(np.abs(q - q[0]).sum(axis=1), 1)         # rounded: ties, which the order must keep stable
    clear = _brute_force(lwr4, arm, obs, clearance, q[:, None, :]).min(axis=(1, 2, 3)) >= 0
    assert 5 < clear.sum() < len(q)
    kept = np.flatnonzero(clear)
    order = kept[np.argsort(l1[kept], kind="stable")]
    members, g_start, g_frame, g_local, g_radius = arm.groups
    ch = lwr4.chain
    for count in (1, 4, 100):
        want: list[int] = []
        for k in order:
            if len(want) < count and all(np.abs(q[k] - q[c]).max() > separation for c in want):
                want.append(int(k))
        got = kernels.pick_postures(q, l1, count, separation, ch._base, ch._sin_part, ch._cos_part, ch.axes,
                                    arm.joint, arm.centers, arm.radii, members, g_start, g_frame, g_local, g_radius,
                                    batch.packed.table, batch.packed.bound, 0, batch.per_item, clearance,
                                    ARC_FACTOR / 2)
        assert got.tolist() == want and len(want) == min(count, len(want))
    assert len(want) > 1


def test_within_limits_and_the_packed_table(lwr4, rng):
    """kernels.within_limits against numpy; pack's table (built row by row) against its fields as the
    module's formula states them: centre, rotation (urdf.rpy_matrix) row-major, half extents, rounding,
    cylinder; padding far away."""
    xi = rng.uniform(lwr4.lower - 0.05, lwr4.upper + 0.05, (40, 6, lwr4.dof))
    xi[::3] = np.clip(xi[::3], lwr4.lower, lwr4.upper)
    want = ((xi >= lwr4.lower) & (xi <= lwr4.upper)).all(axis=(1, 2))
    assert want.any() and not want.all()
    assert np.array_equal(kernels.within_limits(xi, lwr4.lower, lwr4.upper), want)
    from atp.robot.urdf import rpy_matrix
    obs = _scene(rng, 7) + [Obstacle("box", (0.1, 0.2, 0.3), half_extents=(0.1, 0.2, 0.05), name="axis-aligned")]
    packed = pack(obs, pad_to=10)
    for k, o in enumerate(obs):
        row = packed.table[k]
        assert np.array_equal(row[:3], o.center)
        rot = np.eye(3) if o.rpy is None else rpy_matrix(o.rpy)
        assert np.array_equal(row[3:12], rot.reshape(9)) and np.array_equal(packed.rot[k], rot)
        half = ((0, 0, 0) if o.shape == "sphere" else o.half_extents if o.shape == "box"
                else (o.radius, 1e3, o.height / 2))
        assert np.array_equal(row[12:15], half)
        assert row[15] == (o.radius if o.shape == "sphere" else 0.0) and row[16] == (o.shape == "cylinder")
    assert (packed.table[len(obs):, :3] >= 1e5).all() and packed.table.shape == (10, 17)
    assert np.array_equal(packed.cylinder, packed.table[:, 16] > 0.5)


def test_parallel_kernels_are_the_serial_ones_bit_for_bit(lwr4, rng):
    """atp/kernels/parallel.py splits tracks, seeds and trajectories over threads: the results are the
    serial kernels' exactly, for every number of chunks (a thread-safe threading layer must load here)."""
    from atp.kernels import parallel as parallel_kernels

    assert parallel_kernels.available(), "no thread-safe numba threading layer (libgomp or TBB) loaded"
    arm = arm_spheres(lwr4)
    xi = _trajectories(lwr4, rng, 5, t_count=12)
    obs = _on_path(lwr4, arm, xi, rng, 4)
    batch = BatchObstacles.of([obs])
    members, g_start, g_frame, g_local, g_radius = arm.groups
    ch = lwr4.chain
    n, t_count, dof = xi.shape
    ebasis, egram, ekw, kwt = _row_basis(t_count, 1)
    # tracks 1 and 2 with a whole and an axis orientation target (their rows made in the kernel: R = 6)
    ori_mode = np.array([0, 1, 2, 0, 0], dtype=np.int64)
    ori_target = np.stack([np.eye(3), lwr4.fk_pose(xi[1, -1] + 0.05)[:3, :3],
                           np.array([[0, 0, 1.0], [0, 0.6, -0.8], [0, 0, 0]]), np.eye(3), np.eye(3)])
    args = (xi, np.eye(t_count), np.zeros(n, dtype=np.int64), np.full(n, 0.01), lwr4.fk(xi[:, -1] + 0.02),
            np.ones(n, dtype=bool), np.ones(n, dtype=bool), ori_mode == 0, np.zeros((n, 6), dtype=np.int64),
            np.zeros((n, 6, dof)), np.zeros((n, 6)), np.zeros(n, dtype=np.int64), ori_mode, ori_target, ch._base,
            ch._sin_part,
            ch._cos_part, ch.axes, ch.tail, arm.joint, arm.centers, arm.radii, members, g_start, g_frame, g_local,
            g_radius, batch.packed.table, batch.packed.bound, batch.per_item, 0.03, ARC_FACTOR / 2, 0.01, 0.05,
            lwr4.lower + 0.01, lwr4.upper - 0.01, 0.003, 1e-2, 1e-3, ebasis, egram, ekw, kwt,
            np.linspace(0.0, 1.0, t_count), 0.4)
    serial = kernels.iterate(*args)
    ex_args = (xi, ch._base, ch._sin_part, ch._cos_part, ch.axes, arm.joint, arm.centers, arm.radii, members, g_start,
               g_frame, g_local, g_radius, batch.packed.table, batch.packed.bound, np.zeros(n, dtype=np.int64),
               batch.per_item, np.full(n, 0.01), 0.0, ARC_FACTOR / 2, -np.inf)
    ex_serial = kernels.min_excess(*ex_args)
    seeds = rng.uniform(lwr4.lower, lwr4.upper, (40, dof))
    ik_args = (lwr4.fk(lwr4.home[None])[0], np.eye(3), 0, lwr4.lower, lwr4.upper, 30, 1e-5, 1e-2, ch._base,
               ch._sin_part, ch._cos_part, ch.axes, ch.tail)
    ik_serial = chain_kernels.reach(seeds, *ik_args)
    assert (serial[1] < 0).any() and ik_serial[1].any() and (serial[6][1:3] > 0).all()
    for chunks in (2, 3, 5):
        for got, want in zip(parallel_kernels._iterate(chunks, *args), serial):
            assert np.array_equal(got, want, equal_nan=True)
        for got, want in zip(parallel_kernels._min_excess(chunks, *ex_args), ex_serial):
            assert np.array_equal(got, want, equal_nan=True)
        for got, want in zip(parallel_kernels._reach(chunks, seeds, *ik_args), ik_serial):
            assert np.array_equal(got, want)


def test_distance_jacobians_and_cost_gradient_by_finite_differences(lwr4, rng):
    arm = arm_spheres(lwr4)
    obs = _scene(rng, 5)
    batch = BatchObstacles.of([obs])
    xi = _trajectories(lwr4, rng, 3, t_count=6)
    c = evaluate(lwr4, arm, batch, np.zeros(3, dtype=int), np.zeros(3), xi, buffer_m=0.2)
    assert len(c.b) > 10
    jtv = c.jtv
    packed = pack(obs)

    def sd_at(q, s, o):
        ctr = arm.world_centers(lwr4.chain.joint_transforms(q[None]))[0, s]
        return signed_distance(packed, ctr[None], np.array([o]), with_gradient=False)[0][0]

    for k in rng.choice(len(c.b), 12, replace=False):
        q = xi[c.b[k], c.n[k]]
        fd = [(sd_at(q + FD_STEP * d, c.s[k], c.o[k]) - sd_at(q - FD_STEP * d, c.s[k], c.o[k])) / (2 * FD_STEP)
              for d in np.eye(lwr4.dof)]
        assert np.abs(jtv[k] - fd).max() < FD_TOL
    weight = rng.normal(size=len(c.b))
    grad = kernels.cost_gradient(c.b, c.n, c.s, c.pts, c.normal, weight, arm.joint, c.origins, c.axes, 3, c.n_cfg)
    ref = np.zeros_like(grad)
    np.add.at(ref, (c.b, c.n), weight[:, None] * jtv)
    assert np.abs(grad - ref).max() < EXACT


def test_collision_rows_take_the_deepest_pair_of_each_run(lwr4, rng):
    arm = arm_spheres(lwr4)
    xi = _trajectories(lwr4, rng, 4, t_count=20)
    obs = _on_path(lwr4, arm, xi, rng, 6) + _scene(rng, 2)
    c = evaluate(lwr4, arm, BatchObstacles.of([obs]), np.zeros(4, dtype=int), np.full(4, 0.01), xi)
    target = 0.003
    use = np.array([True, True, False, True])
    rows = kernels.collision_rows(c.b, c.n, c.o, c.e, target, 4, len(obs), c.n_cfg, use)
    want = []
    for b in np.flatnonzero(use):
        for o in range(len(obs)):
            hit = np.flatnonzero((c.b == b) & (c.o == o) & (c.e < target))
            ns = sorted(set(c.n[hit].tolist()))
            runs = np.split(ns, np.flatnonzero(np.diff(ns) > 1) + 1) if ns else []
            for run in runs:
                in_run = hit[np.isin(c.n[hit], run)]
                want.append(float(c.e[in_run].min()))
    assert len(want) >= 3
    assert np.allclose(sorted(c.e[rows]), sorted(want))
    assert not np.isin(c.b[rows], [2]).any()
    assert (np.diff(c.b[rows]) >= 0).all()


def test_covariant_update_is_the_damped_projection(lwr4, rng):
    """The kernel's step against the same formula in dense numpy: dxi = s + K^-1 E^T (lam w),
    lam = (E K^-1 E^T o (w w^T) + damping)^-1 (r - w . E s), s the clipped cost step; the joint-limit rows
    as atp.plan.constraints.limit_rows makes them."""
    t_count, dof = 10, lwr4.dof
    arm = arm_spheres(lwr4)
    xi = _trajectories(lwr4, rng, 2, t_count=t_count)
    obs = _on_path(lwr4, arm, xi, rng, 4)
    c = evaluate(lwr4, arm, BatchObstacles.of([obs]), np.zeros(2, dtype=int), np.full(2, 0.01), xi)
    crow = kernels.collision_rows(c.b, c.n, c.o, c.e, 0.003, 2, len(obs), c.n_cfg, np.ones(2, dtype=bool))
    assert len(crow) >= 2
    ebasis, egram, ekw, kwt = _row_basis(t_count, 1)
    grad = rng.normal(size=(2, t_count, dof))
    row_t = np.array([[t_count - 1] * 3 + [3], [t_count - 1] * 3 + [0]])
    row_w = rng.normal(size=(2, 4, dof))
    row_r = rng.normal(size=(2, 4)) * 1e-3
    n_k = np.array([4, 3])
    jtv = c.jtv_of(crow)
    chomp, chomp_max, damp2, cdamp, max_step = 0.01, 0.05, 1e-4, 1e-3, 0.4
    # track 0 with its joint-limit rows, past the limits in two runs of joint 1 and at the end of joint 3
    lo, hi = lwr4.lower + 0.01, lwr4.upper - 0.01
    limits = xi.copy()
    limits[0, 2:4, 1] = hi[1] + 0.02
    limits[0, 6:8, 1] = hi[1] + np.array([0.01, 0.03])
    limits[0, -1, 3] = lo[3] - 0.01
    with_limits = np.array([True, False])
    lt, ld, lr = limit_rows(limits[0], lwr4.lower, lwr4.upper, 0.01)
    assert len(lt) == 3
    out = kernels.covariant_update(grad, kwt, chomp, chomp_max, row_t, row_w, row_r, n_k, limits, with_limits, lo, hi,
                                   crow, c.b[crow], c.n[crow], c.e[crow], jtv, t_count, 0.003, damp2, cdamp, ebasis,
                                   egram, ekw, max_step)
    for b in range(2):
        s = -chomp * (kwt @ grad[b])
        s *= min(1.0, chomp_max / np.abs(s).max())
        mine = c.b[crow] == b
        lim = (lt, np.eye(dof)[ld], lr) if with_limits[b] else (np.zeros(0, dtype=int), np.zeros((0, dof)), np.zeros(0))
        idx = np.concatenate([row_t[b, :n_k[b]], lim[0], t_count + c.n[crow][mine]])
        w = np.concatenate([row_w[b, :n_k[b]], lim[1], jtv[mine]])
        r = np.concatenate([row_r[b, :n_k[b]], lim[2], 0.003 - c.e[crow][mine]])
        d = np.concatenate([np.full(n_k[b] + len(lim[0]), damp2), np.full(mine.sum(), damp2 + cdamp)])
        e_rows = ebasis[idx]                                               # (R, T)
        r = r - np.einsum("rt,td,rd->r", e_rows, s, w)
        lam = np.linalg.solve(egram[np.ix_(idx, idx)] * (w @ w.T) + np.diag(d), r)
        step = s + ekw[:, idx] @ (lam[:, None] * w)
        step *= min(1.0, max_step / np.abs(step).max())
        assert np.abs(out[b] - step).max() < 1e-10


def test_goal_steps_and_reach(lwr4, rng):
    q = rng.uniform(lwr4.lower, lwr4.upper, (8, lwr4.dof)) * 0.5
    goal = lwr4.fk(q + 0.05)
    dq = chain_kernels.goal_steps(q, goal, 1e-2, lwr4.chain._base, lwr4.chain._sin_part, lwr4.chain._cos_part,
                                  lwr4.chain.axes, lwr4.chain.tail)
    jp = lwr4.jacobian(q)[:, :3]
    ref = np.einsum("bji,bj->bi", jp, np.linalg.solve(jp @ np.swapaxes(jp, 1, 2) + 1e-4 * np.eye(3),
                                                       (goal - lwr4.fk(q))[..., None])[..., 0])
    assert np.abs(dq - ref).max() < 1e-12
    # IK: every solution returned reaches the goal (numpy FK), seeds near a solution find one
    target = lwr4.fk_pose(lwr4.home + 0.3)
    seeds = lwr4.home + 0.3 + rng.normal(0, 0.3, (32, lwr4.dof))
    for held in (None, target[:3, :3]):
        orientation = None if held is None else HandOrientation(1e-5, rotation=held)
        sol = reach_batch(lwr4, target[:3, 3], orientation, seeds, lwr4.lower, lwr4.upper, 40, 1e-5, 1e-2)
        assert len(sol) >= 24
        assert np.linalg.norm(lwr4.fk(sol) - target[:3, 3], axis=1).max() < 1e-5
        assert lwr4.within_limits(sol).all()
        if held is not None:
            rot = lwr4.fk_pose(sol)[:, :3, :3]
            assert np.abs(rot - held).max() < 1e-4



def test_iterate_is_the_evaluation_then_the_update_then_the_goal_step(lwr4, rng):
    """kernels.iterate (what atp.plan.avoidance.avoid runs per iteration) against its parts called one by one:
    evaluate, the CHOMP weights, the goal rows from FK, cost_gradient, collision_rows, covariant_update,
    goal_steps; a sampled track (no cost), a track with given rows (no goal rows, no polish)."""
    t_count, dof, n_tracks = 12, lwr4.dof, 3
    arm = arm_spheres(lwr4)
    xi = _trajectories(lwr4, rng, n_tracks, t_count=t_count)
    obs = _on_path(lwr4, arm, xi, rng, 5)
    batch = BatchObstacles.of([obs])
    goal = lwr4.fk(xi[:, -1] + 0.02)
    clearance = np.full(n_tracks, 0.01)
    pushed = np.array([True, False, True])
    given = np.array([False, False, True])          # track 2: its own rows (as via points would give)
    ebasis, egram, ekw, kwt = _row_basis(t_count, 1)
    ramp = np.linspace(0.0, 1.0, t_count)
    lo, hi = lwr4.lower + 0.01, lwr4.upper - 0.01
    row_t = np.zeros((n_tracks, 4), dtype=np.int64)
    row_w = np.zeros((n_tracks, 4, dof))
    row_r = np.zeros((n_tracks, 4))
    row_count = np.zeros(n_tracks, dtype=np.int64)
    row_t[2], row_w[2], row_r[2], row_count[2] = [t_count - 1] * 3 + [5], rng.normal(size=(4, dof)), 1e-3, 4
    buffer, chomp, chomp_max, target, damping, cdamp, max_step = 0.03, 0.01, 0.05, 0.003, 1e-2, 1e-3, 0.4
    members, g_start, g_frame, g_local, g_radius = arm.groups
    ch = lwr4.chain
    nxt, min_e, worst, bound_e, end_hit, goal_err, _ = kernels.iterate(
        xi, np.eye(t_count), np.zeros(n_tracks, dtype=np.int64), clearance, goal, pushed, ~given, ~given, row_t, row_w,
        row_r, row_count, np.zeros(n_tracks, dtype=np.int64), np.tile(np.eye(3), (n_tracks, 1, 1)), ch._base, ch._sin_part, ch._cos_part, ch.axes, ch.tail, arm.joint, arm.centers, arm.radii,
        members, g_start, g_frame, g_local, g_radius, batch.packed.table, batch.packed.bound, batch.per_item, buffer,
        ARC_FACTOR / 2, chomp, chomp_max, lo, hi, target, damping, cdamp, ebasis, egram, ekw, kwt, ramp, max_step)

    c = evaluate(lwr4, arm, batch, np.zeros(n_tracks, dtype=int), clearance, xi, buffer_m=buffer)
    assert len(c.b) > 50 and (c.e < 0).any()
    assert np.array_equal(min_e, c.min_e) and np.array_equal(worst, c.worst)
    hit_end = [bool(((c.b == b) & (c.n == t_count - 1) & (c.e < 0)).any()) for b in range(n_tracks)]
    assert np.array_equal(end_hit, hit_end)
    assert np.abs(goal_err - np.linalg.norm(goal - lwr4.fk(xi[:, -1]), axis=1)).max() < EXACT
    weight = np.where(pushed[c.b], np.where(c.e < 0, -1.0, np.minimum((c.e - buffer) / buffer, 0.0)), 0.0)
    grad = kernels.cost_gradient(c.b, c.n, c.s, c.pts, c.normal, weight, arm.joint, c.origins, c.axes, n_tracks,
                                 t_count)
    rt, rw, rr, rc = row_t.copy(), row_w.copy(), row_r.copy(), row_count.copy()
    jac = lwr4.jacobian(xi[:, -1])[:, :3]
    for b in np.flatnonzero(~given):
        rt[b, :3], rw[b, :3], rr[b, :3], rc[b] = t_count - 1, jac[b], goal[b] - lwr4.fk(xi[b, -1]), 3
    crow = kernels.collision_rows(c.b, c.n, c.o, c.e, target, n_tracks, batch.per_item, t_count,
                                  np.ones(n_tracks, dtype=bool))
    step = kernels.covariant_update(grad, kwt, chomp, chomp_max, rt, rw, rr, rc, xi, ~given, lo, hi, crow, c.b[crow],
                                    c.n[crow], c.e[crow], c.jtv_of(crow), t_count, target, damping**2, cdamp, ebasis,
                                    egram, ekw, max_step)
    want = xi + step
    dq = chain_kernels.goal_steps(np.ascontiguousarray(want[:, -1]), goal, damping, ch._base, ch._sin_part,
                                  ch._cos_part, ch.axes, ch.tail)
    want[~given] += ramp[None, :, None] * dq[~given][:, None, :]
    assert np.abs(nxt - want).max() < 1e-10
    assert np.abs(nxt - xi).max() > 1e-3                  # it moved



@pytest.mark.parametrize("kind", ["whole", "axis"])
def test_iterate_makes_the_orientation_rows(lwr4, rng, kind):
    """A track with an orientation target: kernels.iterate's update is covariant_update with the goal rows
    and the rows of HandOrientation.linearised at its last waypoint, and no goal step after it."""
    t_count, dof = 12, lwr4.dof
    arm = arm_spheres(lwr4)
    xi = _trajectories(lwr4, rng, 1, t_count=t_count)
    obs = _on_path(lwr4, arm, xi, rng, 2)
    batch = BatchObstacles.of([obs])
    goal = lwr4.fk(xi[:, -1] + 0.02)
    rot = lwr4.fk_pose(xi[0, -1] + 0.05)[:3, :3]
    target = (HandOrientation(1e-3, rotation=rot) if kind == "whole" else
              HandOrientation(1e-2, axis=np.array([0, 0, 1.0]), direction=rot @ [0, 0, 1.0]))
    mode, kt = target.kernel_target()
    ebasis, egram, ekw, kwt = _row_basis(t_count, 1)
    lo, hi = lwr4.lower + 0.01, lwr4.upper - 0.01
    members, g_start, g_frame, g_local, g_radius = arm.groups
    ch = lwr4.chain
    zeros = (np.zeros((1, 6), dtype=np.int64), np.zeros((1, 6, dof)), np.zeros((1, 6)), np.zeros(1, dtype=np.int64))
    common = (ch._base, ch._sin_part, ch._cos_part, ch.axes, ch.tail, arm.joint, arm.centers, arm.radii, members,
              g_start, g_frame, g_local, g_radius, batch.packed.table, batch.packed.bound, batch.per_item, 0.03,
              ARC_FACTOR / 2, 0.01, 0.05, lo, hi, 0.003, 1e-2, 1e-3, ebasis, egram, ekw, kwt, np.linspace(0, 1, t_count),
              0.4)
    nxt, *_, angle = kernels.iterate(xi, np.eye(t_count), np.zeros(1, dtype=np.int64), np.full(1, 0.01), goal,
                                     np.ones(1, dtype=bool), np.ones(1, dtype=bool), np.zeros(1, dtype=bool), *zeros,
                                     np.array([mode], dtype=np.int64), kt[None], *common)
    pose, jac = lwr4.fk_and_jacobian(xi[:, -1])
    w, r, want_angle = target.linearised(pose[0, :3, :3], jac[0, 3:])
    assert angle[0] == pytest.approx(want_angle, abs=1e-12)
    k = 3 + len(r)
    rt, rw, rr = np.zeros((1, 6), dtype=np.int64), np.zeros((1, 6, dof)), np.zeros((1, 6))
    rt[0, :k] = t_count - 1
    rw[0, :k] = np.concatenate([jac[0, :3], w])
    rr[0, :k] = np.concatenate([goal[0] - pose[0, :3, 3], r])
    c = evaluate(lwr4, arm, batch, np.zeros(1, dtype=int), np.full(1, 0.01), xi, buffer_m=0.03)
    weight = np.where(c.e < 0, -1.0, np.minimum((c.e - 0.03) / 0.03, 0.0))
    grad = kernels.cost_gradient(c.b, c.n, c.s, c.pts, c.normal, weight, arm.joint, c.origins, c.axes, 1, t_count)
    crow = kernels.collision_rows(c.b, c.n, c.o, c.e, 0.003, 1, batch.per_item, t_count, np.ones(1, dtype=bool))
    step = kernels.covariant_update(grad, kwt, 0.01, 0.05, rt, rw, rr, np.array([k]), xi, np.ones(1, dtype=bool), lo,
                                    hi, crow, c.b[crow], c.n[crow], c.e[crow], c.jtv_of(crow), t_count, 0.003, 1e-4,
                                    1e-3, ebasis, egram, ekw, 0.4)
    assert np.abs(nxt - (xi + step)).max() < 1e-10 and np.abs(step).max() > 1e-4

WARM_CHECK = r"""
import json
import numpy as np
from pathlib import Path
from atp.kernels import chain as chain_kernels
from atp.kernels import collision as collision_kernels
from atp.kernels import parallel as parallel_kernels
from atp.kernels import timing as timing_kernels
from atp.plan.obstacles import Obstacle
from atp.plan.planner import Planner, PlanRequest
from atp.plan.constraints import Constraints, ViaPoint
from atp.store import load_model

def signatures():
    out = {}
    for mod in (chain_kernels, collision_kernels, parallel_kernels, timing_kernels):
        for name in dir(mod):
            f = getattr(mod, name)
            if hasattr(f, "signatures"):
                out[mod.__name__ + "." + name] = [str(s) for s in f.signatures]
    return out

planner = Planner(load_model(Path(__STORE__), "lwr4-grasp"))          # warms the kernels up
before = signatures()
goal = (0.05, -0.6, 0.2)
free = planner.plan_batch([PlanRequest(goal=goal, c=0)])[0]
mid = planner.robot.fk(free.positions[25])
wall = (Obstacle("sphere", tuple(mid), radius=0.06, name="wall"),)
reqs = [PlanRequest(goal=goal, c=0, constraints=Constraints(obstacles=wall)),
        PlanRequest(goal=goal, c=1, constraints=Constraints(obstacles=wall, hold_orientation=True)),
        PlanRequest(goal=goal, c=0, constraints=Constraints(obstacles=wall, via_points=(
            ViaPoint(index=10, joints=tuple(free.positions[10])),)))]
outs = planner.plan_batch(reqs) + planner.plan_batch(reqs[:1])      # several tracks, then one
print(json.dumps({"before": before, "after": signatures(),
                  "kinds": [getattr(o, "avoidance", type(o).__name__) for o in outs]}))
"""


def test_warm_up_compiles_what_a_request_uses():
    """After a Planner is made (its warm-up), plans with obstacles, held orientation and via points
    compile no new kernel version: no request pays for numba's compiler. In a fresh process, so that no
    other test's calls have compiled them first."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    store = Path(__file__).resolve().parents[1] / "model_store"
    out = subprocess.run([sys.executable, "-c", WARM_CHECK.replace("__STORE__", repr(str(store)))], capture_output=True, text=True,
                         timeout=300, check=True)
    res = json.loads(out.stdout.strip().splitlines()[-1])
    assert res["after"] == res["before"], {k: v for k, v in res["after"].items() if res["before"].get(k) != v}
    assert all(k in ("decoded", "other_final_posture", "restart", "sampled") for k in res["kinds"]), res["kinds"]
    assert res["before"]["atp.kernels.collision.iterate"]
    assert res["before"]["atp.kernels.parallel._iterate"] and res["before"]["atp.kernels.parallel._reach"]
    assert res["before"]["atp.kernels.timing.hermite_timing"]

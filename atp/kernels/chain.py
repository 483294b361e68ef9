"""Compiled kernels (numba) over the kinematic chain: joint transforms and frames of many configurations,
the end-effector positions and Jacobians, one damped least-squares goal step, the IK of
atp.robot.ik.reach_batch (one goal, many seeds) and the projection of a trajectory onto a pose at its end
(position and the hand's orientation: atp.robot.orientation's two kinds).

The formulas are atp.robot.kinematics.CompiledChain's (S_i R_i(q) = base_i + sin q sin_part_i + (1 - cos q)
cos_part_i, accumulated along the chain) and atp.robot.ik's; tests check them against those numpy versions.
Loops over small arrays: at one to a few hundred configurations of a 7-joint arm numpy's per-call
overhead was most of the time. Compiled on first use, cached on disk (numba's `cache=True`); they
release the GIL (`nogil=True`).

Shapes: q (M, D) rad; base, sin_part, cos_part (D, 4, 4); axes (D, 3) in the joint frames; tail (4, 4).
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def _chain_into(q, base, sin_part, cos_part, axes, acc, origins, world):
    """One configuration q (D,) -> acc (D, 4, 4), origins (D, 3), world axes (D, 3), filled in place. The
    running product is kept in scalars (its 3 x 4 part), the same arithmetic in the same order as
    acc[i] = acc[i - 1] @ (base_i + sin q_i sin_part_i + (1 - cos q_i) cos_part_i)."""
    d = q.shape[0]
    p00, p01, p02, p03 = 1.0, 0.0, 0.0, 0.0
    p10, p11, p12, p13 = 0.0, 1.0, 0.0, 0.0
    p20, p21, p22, p23 = 0.0, 0.0, 1.0, 0.0
    for i in range(d):
        s = np.sin(q[i])
        c1 = 1.0 - np.cos(q[i])
        l00 = base[i, 0, 0] + s * sin_part[i, 0, 0] + c1 * cos_part[i, 0, 0]
        l01 = base[i, 0, 1] + s * sin_part[i, 0, 1] + c1 * cos_part[i, 0, 1]
        l02 = base[i, 0, 2] + s * sin_part[i, 0, 2] + c1 * cos_part[i, 0, 2]
        l03 = base[i, 0, 3] + s * sin_part[i, 0, 3] + c1 * cos_part[i, 0, 3]
        l10 = base[i, 1, 0] + s * sin_part[i, 1, 0] + c1 * cos_part[i, 1, 0]
        l11 = base[i, 1, 1] + s * sin_part[i, 1, 1] + c1 * cos_part[i, 1, 1]
        l12 = base[i, 1, 2] + s * sin_part[i, 1, 2] + c1 * cos_part[i, 1, 2]
        l13 = base[i, 1, 3] + s * sin_part[i, 1, 3] + c1 * cos_part[i, 1, 3]
        l20 = base[i, 2, 0] + s * sin_part[i, 2, 0] + c1 * cos_part[i, 2, 0]
        l21 = base[i, 2, 1] + s * sin_part[i, 2, 1] + c1 * cos_part[i, 2, 1]
        l22 = base[i, 2, 2] + s * sin_part[i, 2, 2] + c1 * cos_part[i, 2, 2]
        l23 = base[i, 2, 3] + s * sin_part[i, 2, 3] + c1 * cos_part[i, 2, 3]
        if i > 0:
            n00 = p00 * l00 + p01 * l10 + p02 * l20
            n01 = p00 * l01 + p01 * l11 + p02 * l21
            n02 = p00 * l02 + p01 * l12 + p02 * l22
            n03 = p00 * l03 + p01 * l13 + p02 * l23 + p03
            n10 = p10 * l00 + p11 * l10 + p12 * l20
            n11 = p10 * l01 + p11 * l11 + p12 * l21
            n12 = p10 * l02 + p11 * l12 + p12 * l22
            n13 = p10 * l03 + p11 * l13 + p12 * l23 + p13
            n20 = p20 * l00 + p21 * l10 + p22 * l20
            n21 = p20 * l01 + p21 * l11 + p22 * l21
            n22 = p20 * l02 + p21 * l12 + p22 * l22
            n23 = p20 * l03 + p21 * l13 + p22 * l23 + p23
            p00, p01, p02, p03 = n00, n01, n02, n03
            p10, p11, p12, p13 = n10, n11, n12, n13
            p20, p21, p22, p23 = n20, n21, n22, n23
        else:
            p00, p01, p02, p03 = l00, l01, l02, l03
            p10, p11, p12, p13 = l10, l11, l12, l13
            p20, p21, p22, p23 = l20, l21, l22, l23
        acc[i, 0, 0], acc[i, 0, 1], acc[i, 0, 2], acc[i, 0, 3] = p00, p01, p02, p03
        acc[i, 1, 0], acc[i, 1, 1], acc[i, 1, 2], acc[i, 1, 3] = p10, p11, p12, p13
        acc[i, 2, 0], acc[i, 2, 1], acc[i, 2, 2], acc[i, 2, 3] = p20, p21, p22, p23
        acc[i, 3, 0], acc[i, 3, 1], acc[i, 3, 2], acc[i, 3, 3] = 0.0, 0.0, 0.0, 1.0
        origins[i, 0], origins[i, 1], origins[i, 2] = p03, p13, p23
        ax, ay, az = axes[i, 0], axes[i, 1], axes[i, 2]
        world[i, 0] = p00 * ax + p01 * ay + p02 * az
        world[i, 1] = p10 * ax + p11 * ay + p12 * az
        world[i, 2] = p20 * ax + p21 * ay + p22 * az


@njit(cache=True, nogil=True)
def joint_transforms(q, base, sin_part, cos_part, axes):
    """q (M, D) -> (acc (M, D, 4, 4), origins (M, D, 3), world axes (M, D, 3)): acc[:, i] = S_0 R_0(q_0) ...
    S_i R_i(q_i) (CompiledChain.joint_transforms); each joint's origin and axis in the base frame."""
    m, d = q.shape
    acc = np.empty((m, d, 4, 4))
    origins = np.empty((m, d, 3))
    world = np.empty((m, d, 3))
    for k in range(m):
        _chain_into(q[k], base, sin_part, cos_part, axes, acc[k], origins[k], world[k])
    return acc, origins, world


@njit(cache=True, nogil=True)
def _ee(acc, tail, pos, rot):
    """End-effector position (3,) and rotation (3, 3) from acc (D, 4, 4) and tail, in place."""
    last = acc.shape[0] - 1
    for r in range(3):
        a0, a1, a2 = acc[last, r, 0], acc[last, r, 1], acc[last, r, 2]
        pos[r] = a0 * tail[0, 3] + a1 * tail[1, 3] + a2 * tail[2, 3] + acc[last, r, 3]
        for col in range(3):
            rot[r, col] = a0 * tail[0, col] + a1 * tail[1, col] + a2 * tail[2, col]


@njit(cache=True, nogil=True)
def _errors(pos, rot, goal, target_rot, mode, err, basis):
    """err (3, 6 or 5,): goal - pos, then by mode (atp.robot.orientation): 1, the rotation vector taking rot
    to target_rot (orientation_error); 2, the rotation vector taking the hand axis rot @ target_rot[0] onto
    the direction target_rot[1], in the basis (2, 3) of the plane perpendicular to that axis, which is
    written into basis (axis_error); in place -> the largest |err| (an angle, for mode 2)."""
    for r in range(3):
        err[r] = goal[r] - pos[r]
    worst = 0.0
    if mode == 1:
        m = np.empty((3, 3))
        for r in range(3):
            for col in range(3):
                m[r, col] = (target_rot[r, 0] * rot[col, 0] + target_rot[r, 1] * rot[col, 1]
                             + target_rot[r, 2] * rot[col, 2])
        cos_a = min(1.0, max(-1.0, (m[0, 0] + m[1, 1] + m[2, 2] - 1.0) / 2.0))
        angle = np.arccos(cos_a)
        s = np.sin(angle)
        scale = angle / (2.0 * s) if s > 1e-9 else 0.5
        err[3] = (m[2, 1] - m[1, 2]) * scale
        err[4] = (m[0, 2] - m[2, 0]) * scale
        err[5] = (m[1, 0] - m[0, 1]) * scale
    elif mode == 2:
        a = np.empty(3)
        for r in range(3):
            a[r] = rot[r, 0] * target_rot[0, 0] + rot[r, 1] * target_rot[0, 1] + rot[r, 2] * target_rot[0, 2]
        d = target_rot[1]
        cx, cy, cz = a[1] * d[2] - a[2] * d[1], a[2] * d[0] - a[0] * d[2], a[0] * d[1] - a[1] * d[0]
        s = np.sqrt(cx * cx + cy * cy + cz * cz)
        c = min(1.0, max(-1.0, a[0] * d[0] + a[1] * d[1] + a[2] * d[2]))
        angle = np.arctan2(s, c)
        # the basis perpendicular to a (atp.robot.orientation.perpendicular_basis)
        hx, hy, hz = (1.0, 0.0, 0.0) if abs(a[0]) < 0.9 else (0.0, 1.0, 0.0)
        ux, uy, uz = a[1] * hz - a[2] * hy, a[2] * hx - a[0] * hz, a[0] * hy - a[1] * hx
        un = np.sqrt(ux * ux + uy * uy + uz * uz)
        ux, uy, uz = ux / un, uy / un, uz / un
        basis[0, 0], basis[0, 1], basis[0, 2] = ux, uy, uz
        basis[1, 0], basis[1, 1], basis[1, 2] = a[1] * uz - a[2] * uy, a[2] * ux - a[0] * uz, a[0] * uy - a[1] * ux
        if s > 0.0:
            ex, ey, ez = cx * angle / s, cy * angle / s, cz * angle / s
        else:
            ex, ey, ez = ux * angle, uy * angle, uz * angle
        for r in range(2):
            err[3 + r] = basis[r, 0] * ex + basis[r, 1] * ey + basis[r, 2] * ez
        worst = angle
    for r in range(err.shape[0]):
        worst = max(worst, abs(err[r]))
    return worst


@njit(cache=True, nogil=True)
def _jacobian_into(pos, origins, world, mode, basis, jac):
    """The rows of the geometric Jacobian at the point pos (3,) into jac (3, 6 or 5, D): rows 0-2 a_i x (pos -
    o_i); mode 1, rows 3-5 a_i; mode 2, rows 3-4 basis[r] . a_i; origins and world axes (D, 3)."""
    for i in range(origins.shape[0]):
        lx, ly, lz = pos[0] - origins[i, 0], pos[1] - origins[i, 1], pos[2] - origins[i, 2]
        ax, ay, az = world[i, 0], world[i, 1], world[i, 2]
        jac[0, i] = ay * lz - az * ly
        jac[1, i] = az * lx - ax * lz
        jac[2, i] = ax * ly - ay * lx
        if mode == 1:
            jac[3, i], jac[4, i], jac[5, i] = ax, ay, az
        elif mode == 2:
            for r in range(2):
                jac[3 + r, i] = basis[r, 0] * ax + basis[r, 1] * ay + basis[r, 2] * az


@njit(cache=True, nogil=True)
def _damped_solve(jac, err, damping, gram, sol):
    """sol = (J J^T + damping^2 I)^-1 err for jac (R, D), err (R,), in place (gram (R, R) scratch); the
    damped least-squares step is then J^T sol."""
    rows, d = jac.shape
    for r in range(rows):
        for col in range(rows):
            v = 0.0
            for i in range(d):
                v += jac[r, i] * jac[col, i]
            gram[r, col] = v
        gram[r, r] += damping * damping
    _cholesky_solve(gram, err, sol)


@njit(cache=True, nogil=True)
def reach(seeds, goal, target_rot, mode, lower, upper, iterations, tolerance_m, damping, base, sin_part, cos_part,
          axes, tail):
    """Damped least-squares IK of every seed (K, D) for the goal position (3,) and, by mode (0 none, 1 the
    rotation target_rot (3, 3): six rows, 2 the axis target_rot[0] (hand frame) along target_rot[1] (base
    frame): five rows; atp.robot.orientation), clipped to [lower, upper] after each step, a seed stopping once
    every error is below tolerance_m / 100 -> (q (K, D), ok (K,): within tolerance_m, and rad, of the goal).
    The step: dq = J^T (J J^T + damping^2 I)^-1 err (atp.robot.ik.reach_batch)."""
    k_count, d = seeds.shape
    rows = 6 if mode == 1 else 5 if mode == 2 else 3
    q_out = np.empty((k_count, d))
    ok = np.zeros(k_count, dtype=np.bool_)
    acc = np.empty((d, 4, 4))
    origins = np.empty((d, 3))
    world = np.empty((d, 3))
    pos = np.empty(3)
    rot = np.empty((3, 3))
    err = np.empty(rows)
    basis = np.zeros((2, 3))
    jac = np.empty((rows, d))
    gram = np.empty((rows, rows))
    sol = np.empty(rows)
    for k in range(k_count):
        q = np.minimum(np.maximum(seeds[k].copy(), lower), upper)
        for _ in range(iterations):
            _chain_into(q, base, sin_part, cos_part, axes, acc, origins, world)
            _ee(acc, tail, pos, rot)
            if _errors(pos, rot, goal, target_rot, mode, err, basis) < tolerance_m * 1e-2:
                break
            _jacobian_into(pos, origins, world, mode, basis, jac)
            _damped_solve(jac, err, damping, gram, sol)
            for i in range(d):
                v = q[i]
                for r in range(rows):
                    v += jac[r, i] * sol[r]
                q[i] = min(max(v, lower[i]), upper[i])
        _chain_into(q, base, sin_part, cos_part, axes, acc, origins, world)
        _ee(acc, tail, pos, rot)
        angle = _errors(pos, rot, goal, target_rot, mode, err, basis)
        pe = np.sqrt(err[0] * err[0] + err[1] * err[1] + err[2] * err[2])
        good = pe < tolerance_m
        if mode == 1:
            good = good and np.sqrt(err[3] * err[3] + err[4] * err[4] + err[5] * err[5]) < tolerance_m
        elif mode == 2:
            good = good and angle < tolerance_m
        ok[k] = good
        q_out[k] = q
    return q_out, ok


@njit(cache=True, nogil=True)
def _pose_errors(pos, rot, goal, target_rot, mode, err, basis):
    """_errors, then (position error (m), angle to the orientation target (rad, 0 for mode 0))."""
    _errors(pos, rot, goal, target_rot, mode, err, basis)
    pe = np.sqrt(err[0] * err[0] + err[1] * err[1] + err[2] * err[2])
    if mode == 1:
        return pe, np.sqrt(err[3] * err[3] + err[4] * err[4] + err[5] * err[5])
    if mode == 2:
        return pe, _axis_angle(rot, target_rot)
    return pe, 0.0


@njit(cache=True, nogil=True)
def _axis_angle(rot, target_rot):
    """The angle between the hand axis rot @ target_rot[0] and the direction target_rot[1] (rad)."""
    a = rot @ target_rot[0]
    d = target_rot[1]
    cx, cy, cz = a[1] * d[2] - a[2] * d[1], a[2] * d[0] - a[0] * d[2], a[0] * d[1] - a[1] * d[0]
    return np.arctan2(np.sqrt(cx * cx + cy * cy + cz * cz), a[0] * d[0] + a[1] * d[1] + a[2] * d[2])


@njit(cache=True, nogil=True)
def pose_projection(xi, goal, target_rot, mode, ramp, target_m, target_rad, iterations, damping, max_step, base,
                    sin_part, cos_part, axes, tail):
    """The projection of one trajectory xi (T, D) (in place) onto the goal position (3,) and the hand's
    final orientation (mode and target_rot as reach's), every row at the last waypoint: each iteration
    xi_t += ramp_t dq, dq the damped least-squares step J^T (J J^T + damping^2 I)^-1 err of the last
    waypoint (at most max_step rad per joint), until the position error is below target_m and the angle
    below target_rad or iterations are spent (atp.plan.projection._project_goal_batch).
    -> (iterations taken, raw position error (m), raw angle (rad), final position error, final angle)."""
    t_count, d = xi.shape
    rows = 6 if mode == 1 else 5 if mode == 2 else 3
    acc = np.empty((d, 4, 4))
    origins = np.empty((d, 3))
    world = np.empty((d, 3))
    pos = np.empty(3)
    rot = np.empty((3, 3))
    err = np.empty(rows)
    basis = np.zeros((2, 3))
    jac = np.empty((rows, d))
    gram = np.empty((rows, rows))
    sol = np.empty(rows)
    dq = np.empty(d)
    raw_pe, raw_angle, pe, angle = 0.0, 0.0, 0.0, 0.0
    taken = 0
    for it in range(iterations + 1):
        _chain_into(xi[t_count - 1], base, sin_part, cos_part, axes, acc, origins, world)
        _ee(acc, tail, pos, rot)
        pe, angle = _pose_errors(pos, rot, goal, target_rot, mode, err, basis)
        if it == 0:
            raw_pe, raw_angle = pe, angle
        if (pe < target_m and angle < target_rad) or it == iterations:
            break
        _jacobian_into(pos, origins, world, mode, basis, jac)
        _damped_solve(jac, err, damping, gram, sol)
        biggest = 0.0
        for i in range(d):
            v = 0.0
            for r in range(rows):
                v += jac[r, i] * sol[r]
            dq[i] = v
            biggest = max(biggest, abs(v))
        scale = max_step / biggest if biggest > max_step else 1.0
        for t in range(t_count):
            f = ramp[t] * scale
            for i in range(d):
                xi[t, i] += f * dq[i]
        taken += 1
    return taken, raw_pe, raw_angle, pe, angle


@njit(cache=True, nogil=True)
def _cholesky_solve(a, b, x):
    """x = a^-1 b for a symmetric positive definite (n, n) (small n), in place into x (n,); a is overwritten
    by its Cholesky factor."""
    n = a.shape[0]
    for j in range(n):
        s = a[j, j]
        for k in range(j):
            s -= a[j, k] * a[j, k]
        a[j, j] = np.sqrt(s)
        for i in range(j + 1, n):
            s = a[i, j]
            for k in range(j):
                s -= a[i, k] * a[j, k]
            a[i, j] = s / a[j, j]
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= a[i, k] * x[k]
        x[i] = s / a[i, i]
    for i in range(n - 1, -1, -1):
        s = x[i]
        for k in range(i + 1, n):
            s -= a[k, i] * x[k]
        x[i] = s / a[i, i]


@njit(cache=True, nogil=True)
def ee_position_jacobian(acc, origins, world, tail):
    """From joint transforms acc (K, D, 4, 4), origins and world axes (K, D, 3) -> (end-effector positions
    (K, 3), their Jacobians (K, 3, D): a_i x (p - o_i))."""
    k_count, d = origins.shape[0], origins.shape[1]
    pos = np.empty((k_count, 3))
    jac = np.empty((k_count, 3, d))
    rot = np.empty((3, 3))
    no_basis = np.zeros((2, 3))
    for k in range(k_count):
        _ee(acc[k], tail, pos[k], rot)
        _jacobian_into(pos[k], origins[k], world[k], 0, no_basis, jac[k])
    return pos, jac


@njit(cache=True, nogil=True)
def goal_steps(q, goal, damping, base, sin_part, cos_part, axes, tail):
    """One damped least-squares position step of each configuration q (K, D) towards its goal (K, 3):
    dq = J^T (J J^T + damping^2 I)^-1 (goal - p) -> dq (K, D)."""
    k_count, d = q.shape
    acc = np.empty((d, 4, 4))
    origins = np.empty((d, 3))
    world = np.empty((d, 3))
    pos = np.empty(3)
    rot = np.empty((3, 3))
    jac = np.empty((3, d))
    gram = np.empty((3, 3))
    err = np.empty(3)
    sol = np.empty(3)
    dq = np.empty((k_count, d))
    no_basis = np.zeros((2, 3))
    for k in range(k_count):
        _chain_into(q[k], base, sin_part, cos_part, axes, acc, origins, world)
        _ee(acc, tail, pos, rot)
        _jacobian_into(pos, origins, world, 0, no_basis, jac)
        for r in range(3):
            err[r] = goal[k, r] - pos[r]
        _damped_solve(jac, err, damping, gram, sol)
        for i in range(d):
            dq[k, i] = jac[0, i] * sol[0] + jac[1, i] * sol[1] + jac[2, i] * sol[2]
    return dq


def warm_up() -> None:
    """Compile (or load from numba's cache) every kernel, on tiny inputs."""
    d = 2
    eye = np.broadcast_to(np.eye(4), (d, 4, 4)).copy()
    zero = np.zeros((d, 4, 4))
    axes = np.tile([0.0, 0.0, 1.0], (d, 1))
    joint_transforms(np.zeros((1, d)), eye, zero, zero, axes)
    for mode in (0, 2):     # one compiled version for every mode (an int64)
        reach(np.zeros((1, d)), np.zeros(3), np.eye(3), mode, np.full(d, -1.0), np.ones(d), 2, 1e-6, 1e-2, eye, zero,
              zero, axes, np.eye(4))
    acc, origins, world = joint_transforms(np.zeros((1, d)), eye, zero, zero, axes)
    ee_position_jacobian(acc, origins, world, np.eye(4))
    goal_steps(np.zeros((1, d)), np.zeros((1, 3)), 1e-2, eye, zero, zero, axes, np.eye(4))
    pose_projection(np.zeros((3, d)), np.zeros(3), np.eye(3), 1, np.linspace(0.0, 1.0, 3), 1e-6, 1e-6, 2, 1e-4,
                    0.2, eye, zero, zero, axes, np.eye(4))

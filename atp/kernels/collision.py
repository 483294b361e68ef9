"""Compiled kernels (numba) of the collision-free projection's inner loop: the arm's sphere centres, the
near sphere-obstacle pairs with their signed distances and normals, the CHOMP cost's joint-space
gradient, the pairs' distance Jacobians, the collision rows, the joint-limit rows and the covariant
update of each trajectory; the clearance check without pairs (min_excess), the goal postures' pick and
the joint-limit judgement.

They compute the formulas that atp/plan/avoidance.py documents (atp/plan/obstacles.signed_distance and
atp/plan/constraints.limit_rows stay the numpy references; tests compare the kernels with them). Loops over
small arrays: at planning sizes (one to a few dozen trajectories of 50 configurations, 26 spheres, up to
10 obstacles) numpy's per-call overhead was most of a plan's time (~1.2 ms per evaluation, ~25 calls
an iteration); compiled, an evaluation costs what its pairs cost (~30 ns a signed distance).

Compiled on first use and cached on disk next to this file (numba's `cache=True`; `warm_up()` does it
ahead of a first request). They release the GIL (`nogil=True`: they touch no Python object), so the
service's two lanes run them side by side. Pure functions of float64 / int64 arrays; shapes in each
docstring. M configurations, D joints, S spheres, R obstacle rows (atp.plan.obstacles.PackedObstacles.table,
17 columns), B trajectories of N configurations, K pairs.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from atp.kernels import chain as chain_kernels
from atp.kernels import cache as kernel_cache
from atp.kernels.chain import (_chain_into, _cholesky_solve, _ee, _jacobian_into, _pose_errors, ee_position_jacobian,
                               goal_steps, joint_transforms)

# the chain kernels are compiled into these: their cache goes with chain_kernels.py (atp/kernels/cache.py)
kernel_cache.drop_stale(__file__, [chain_kernels.__file__])


@njit(cache=True, nogil=True)
def sphere_centers(acc, frame, local):
    """acc (M, D, 4, 4), frame (S,) the joint each sphere moves with (-1: the base), local (S, 3) its
    centre in that frame -> centres (M, S, 3), base frame."""
    m = acc.shape[0]
    s_count = frame.shape[0]
    out = np.empty((m, s_count, 3))
    for k in range(m):
        for s in range(s_count):
            f = frame[s]
            if f < 0:
                for r in range(3):
                    out[k, s, r] = local[s, r]
            else:
                for r in range(3):
                    out[k, s, r] = (acc[k, f, r, 0] * local[s, 0] + acc[k, f, r, 1] * local[s, 1]
                                    + acc[k, f, r, 2] * local[s, 2] + acc[k, f, r, 3])
    return out


@njit(cache=True, nogil=True)
def _signed_distance(table, r, px, py, pz):
    """One point's signed distance (m) to the obstacle of table (R, 17) row r and its unit gradient:
    atp.plan.obstacles.signed_distance for one pair, the same formula and the same tie rules."""
    dx, dy, dz = px - table[r, 0], py - table[r, 1], pz - table[r, 2]
    lx = table[r, 3] * dx + table[r, 6] * dy + table[r, 9] * dz
    ly = table[r, 4] * dx + table[r, 7] * dy + table[r, 10] * dz
    lz = table[r, 5] * dx + table[r, 8] * dy + table[r, 11] * dz
    cyl = table[r, 16] > 0.5
    rho = np.sqrt(lx * lx + ly * ly)
    if cyl:
        ux, uy = rho, 0.0
    else:
        ux, uy = abs(lx), abs(ly)
    uz = abs(lz)
    qx, qy, qz = ux - table[r, 12], uy - table[r, 13], uz - table[r, 14]
    ppx, ppy, ppz = max(qx, 0.0), max(qy, 0.0), max(qz, 0.0)
    out_len = np.sqrt(ppx * ppx + ppy * ppy + ppz * ppz)
    qmax = max(max(qx, qy), qz)
    sd = out_len + min(qmax, 0.0) - table[r, 15]
    if out_len > 0:
        gx, gy, gz = ppx / out_len, ppy / out_len, ppz / out_len
    elif qx >= qy and qx >= qz:
        gx, gy, gz = 1.0, 0.0, 0.0
    elif qy >= qz:
        gx, gy, gz = 0.0, 1.0, 0.0
    else:
        gx, gy, gz = 0.0, 0.0, 1.0
    sx = 1.0 if lx >= 0 else -1.0
    sy = 1.0 if ly >= 0 else -1.0
    sz = 1.0 if lz >= 0 else -1.0
    if cyl:
        if rho <= 1e-12:
            rx, ry = 1.0, 0.0
        else:
            rx, ry = lx / rho, ly / rho
        glx, gly = gx * rx, gx * ry
    else:
        glx, gly = gx * sx, gy * sy
    glz = gz * sz
    return (sd, table[r, 3] * glx + table[r, 4] * gly + table[r, 5] * glz, table[r, 6] * glx + table[r, 7] * gly + table[r, 8] * glz,
            table[r, 9] * glx + table[r, 10] * gly + table[r, 11] * glz)


@njit(cache=True, nogil=True)
def signed_distances(table, points, index):
    """points (K, 3), index (K,) rows of table -> (sd (K,) m, gradient (K, 3))."""
    k_count = points.shape[0]
    sd = np.empty(k_count)
    grad = np.empty((k_count, 3))
    for k in range(k_count):
        sd[k], grad[k, 0], grad[k, 1], grad[k, 2] = _signed_distance(table, index[k], points[k, 0], points[k, 1],
                                                                     points[k, 2])
    return sd, grad


@njit(cache=True, nogil=True)
def _swept_margins(centers, arc_half, margin):
    """Each sphere's swept margin along one trajectory, into margin (N, S) (zeros on entry): arc_half times
    the longer of the chords its centre (centers (N, S, 3)) travels to the neighbouring configurations."""
    n_cfg, s_count, _ = centers.shape
    for n in range(n_cfg - 1):
        for s in range(s_count):
            ddx = centers[n + 1, s, 0] - centers[n, s, 0]
            ddy = centers[n + 1, s, 1] - centers[n, s, 1]
            ddz = centers[n + 1, s, 2] - centers[n, s, 2]
            ch = np.sqrt(ddx * ddx + ddy * ddy + ddz * ddz) * arc_half
            if ch > margin[n, s]:
                margin[n, s] = ch
            if ch > margin[n + 1, s]:
                margin[n + 1, s] = ch


@njit(cache=True, nogil=True)
def near_pairs(centers, radii, g_centers, g_radius, members, g_start, table, bound, row0, per_item, clearance,
               buffer_m, arc_half):
    """The sphere-obstacle pairs with excess clearance e < buffer_m over the swept motions of B
    trajectories: centres (B, N, S, 3), radii (S,); the spheres in groups (group g: the spheres
    members[g_start[g]:g_start[g + 1]]) each inside a sphere of centre g_centers (B, N, G, 3) and radius
    g_radius (G,); obstacle rows table (R, 17) and bound (R,) (the radius of a sphere about each centre
    containing it), trajectory b's obstacles the rows row0[b] .. row0[b] + per_item - 1, clearance (B,)
    m; arc_half: ARC_FACTOR / 2.

    e = sd - radius - clearance - margin, margin = arc_half * max(adjacent chords of the centre). Broad
    phase: a group is skipped for an obstacle when its sphere, grown by the group's largest margin, keeps
    clear of the obstacle's bounding sphere by clearance + buffer (no pair of it can be near, by the
    triangle inequality); then a pair's sd is computed when |c - o| < slack + bound + buffer.
    -> (b, n, s, o (K,) int; e (K,); pts (K, 3); normal (K, 3); min_e (B,) inf when nothing is near;
    worst (B,) the obstacle of min_e, -1; bound_e (B,) when nothing is near, a lower bound of every e by
    the bounding spheres, else nan). Pairs in (b, n, group, o, sphere) order."""
    b_count, n_cfg, s_count, _ = centers.shape
    g_count = g_radius.shape[0]
    margin = np.zeros((b_count, n_cfg, s_count))
    g_margin = np.zeros((b_count, n_cfg, g_count))
    for b in range(b_count):
        _swept_margins(centers[b], arc_half, margin[b])
        for n in range(n_cfg):
            for g in range(g_count):
                for a in range(g_start[g], g_start[g + 1]):
                    g_margin[b, n, g] = max(g_margin[b, n, g], margin[b, n, members[a]])
    # broad phase: the pairs near (rows b, n, s, o of a buffer grown by doubling), and the bound of the
    # tracks with none
    found = np.empty((4096, 4), dtype=np.int64)
    count = 0
    bound_e = np.full(b_count, np.nan)
    for b in range(b_count):
        first = count
        lower = np.inf
        for n in range(n_cfg):
            for g in range(g_count):
                g_slack = g_radius[g] + g_margin[b, n, g] + clearance[b]
                for o in range(per_item):
                    r = row0[b] + o
                    ddx = g_centers[b, n, g, 0] - table[r, 0]
                    ddy = g_centers[b, n, g, 1] - table[r, 1]
                    ddz = g_centers[b, n, g, 2] - table[r, 2]
                    d2 = ddx * ddx + ddy * ddy + ddz * ddz
                    reach = g_slack + bound[r] + buffer_m
                    if d2 >= reach * reach:
                        if count == first:
                            lower = min(lower, np.sqrt(d2) - g_slack - bound[r])
                        continue
                    for a in range(g_start[g], g_start[g + 1]):
                        s = members[a]
                        slack = margin[b, n, s] + radii[s] + clearance[b]
                        ddx = centers[b, n, s, 0] - table[r, 0]
                        ddy = centers[b, n, s, 1] - table[r, 1]
                        ddz = centers[b, n, s, 2] - table[r, 2]
                        d2 = ddx * ddx + ddy * ddy + ddz * ddz
                        reach = slack + bound[r] + buffer_m
                        if d2 < reach * reach:
                            if count == found.shape[0]:
                                grown = np.empty((2 * count, 4), dtype=np.int64)
                                grown[:count] = found
                                found = grown
                            found[count, 0], found[count, 1], found[count, 2], found[count, 3] = b, n, s, o
                            count += 1
                        elif count == first:
                            lower = min(lower, np.sqrt(d2) - slack - bound[r])
        if count == first:
            bound_e[b] = lower
    # narrow phase: the near pairs' signed distances
    bi = np.empty(count, dtype=np.int64)
    ni = np.empty(count, dtype=np.int64)
    si = np.empty(count, dtype=np.int64)
    oi = np.empty(count, dtype=np.int64)
    e = np.empty(count)
    pts = np.empty((count, 3))
    normal = np.empty((count, 3))
    min_e = np.full(b_count, np.inf)
    worst = np.full(b_count, -1, dtype=np.int64)
    for k in range(count):
        b, n, s, o = found[k, 0], found[k, 1], found[k, 2], found[k, 3]
        r = row0[b] + o
        cx, cy, cz = centers[b, n, s, 0], centers[b, n, s, 1], centers[b, n, s, 2]
        sd, gx, gy, gz = _signed_distance(table, r, cx, cy, cz)
        bi[k], ni[k], si[k], oi[k] = b, n, s, o
        e[k] = sd - (margin[b, n, s] + radii[s] + clearance[b])
        pts[k, 0], pts[k, 1], pts[k, 2] = cx, cy, cz
        normal[k, 0], normal[k, 1], normal[k, 2] = gx, gy, gz
        if e[k] < min_e[b]:
            min_e[b] = e[k]
            worst[b] = o
    return bi, ni, si, oi, e, pts, normal, min_e, worst, bound_e


@njit(cache=True, nogil=True)
def distance_jacobians(b, n, s, pts, normal, frame, origins, axes, n_cfg, sel):
    """J_s(q_n)^T normal of the pairs sel (R,) -> (R, D): (a_i x (c - o_i)) . g for the joints i up to
    the sphere's frame, 0 after. b, n, s (K,); pts, normal (K, 3); frame (S,); origins, axes (B N, D, 3)."""
    dof = origins.shape[1]
    out = np.zeros((sel.shape[0], dof))
    for r in range(sel.shape[0]):
        k = sel[r]
        flat = b[k] * n_cfg + n[k]
        for i in range(frame[s[k]] + 1):
            ax, ay, az = axes[flat, i, 0], axes[flat, i, 1], axes[flat, i, 2]
            lx = pts[k, 0] - origins[flat, i, 0]
            ly = pts[k, 1] - origins[flat, i, 1]
            lz = pts[k, 2] - origins[flat, i, 2]
            out[r, i] = ((ay * lz - az * ly) * normal[k, 0] + (az * lx - ax * lz) * normal[k, 1]
                         + (ax * ly - ay * lx) * normal[k, 2])
    return out


@njit(cache=True, nogil=True)
def cost_gradient(b, n, s, pts, normal, weight, frame, origins, axes, b_count, n_cfg):
    """sum_k weight_k J_{s_k}(q_{n_k})^T normal_k per configuration -> (B, N, D); weight (K,), the rest as
    in distance_jacobians."""
    dof = origins.shape[1]
    out = np.zeros((b_count, n_cfg, dof))
    for k in range(b.shape[0]):
        w = weight[k]
        if w == 0.0:
            continue
        flat = b[k] * n_cfg + n[k]
        gx, gy, gz = w * normal[k, 0], w * normal[k, 1], w * normal[k, 2]
        for i in range(frame[s[k]] + 1):
            ax, ay, az = axes[flat, i, 0], axes[flat, i, 1], axes[flat, i, 2]
            lx = pts[k, 0] - origins[flat, i, 0]
            ly = pts[k, 1] - origins[flat, i, 1]
            lz = pts[k, 2] - origins[flat, i, 2]
            out[b[k], n[k], i] += (ay * lz - az * ly) * gx + (az * lx - ax * lz) * gy + (ax * ly - ay * lx) * gz
    return out


@njit(cache=True, nogil=True)
def collision_rows(b, n, o, e, target, b_count, per_item, n_cfg, use):
    """For each trajectory b with use[b], obstacle and run of consecutive configurations where that
    obstacle's closest pair has e < target, the deepest pair -> pair indices (R,), by trajectory, then
    obstacle, then configuration. b, n, o (K,) int; e (K,) m; use (B,) bool."""
    best = np.full((b_count, per_item, n_cfg), np.inf)
    arg = np.full((b_count, per_item, n_cfg), -1, dtype=np.int64)
    for k in range(b.shape[0]):
        if use[b[k]] and e[k] < target and e[k] < best[b[k], o[k], n[k]]:
            best[b[k], o[k], n[k]] = e[k]
            arg[b[k], o[k], n[k]] = k
    rows = np.empty(b_count * per_item * n_cfg, dtype=np.int64)
    r = 0
    for bb in range(b_count):
        if not use[bb]:
            continue
        for oo in range(per_item):
            deepest = -1
            for nn in range(n_cfg + 1):
                if nn < n_cfg and arg[bb, oo, nn] >= 0:
                    if deepest < 0 or best[bb, oo, nn] < e[deepest]:
                        deepest = arg[bb, oo, nn]
                elif deepest >= 0:
                    rows[r] = deepest
                    r += 1
                    deepest = -1
    return rows[:r]


@njit(cache=True, nogil=True)
def min_excess(q, base, sin_part, cos_part, axes, frame, local, radii, members, g_start, g_frame, g_local, g_radius,
               table, bound, row0, per_item, clearance, buffer_m, arc_half, stop_below):
    """near_pairs' (min_e, worst, bound_e) of B trajectories of N configurations q (B, N, D) (their joint
    transforms and sphere centres computed here, one trajectory at a time), without the pairs: a pair's
    signed distance is computed only when the triangle inequality's lower bound of its e (from the group
    or sphere centre's distance to the obstacle's bounding sphere) is not above the smallest e found so
    far, so the result is near_pairs' exactly (the same candidates, the same order, the same ties). A
    trajectory's search stops once its smallest e is below stop_below (-inf: never; 0: enough to say it
    collides, min_e then being some e < 0, not the smallest). Arguments as joint_transforms,
    sphere_centers and near_pairs. -> (min_e (B,), worst (B,), bound_e (B,))."""
    b_count, n_cfg, dof = q.shape
    s_count = frame.shape[0]
    g_count = g_radius.shape[0]
    acc = np.empty((n_cfg, dof, 4, 4))
    origins = np.empty((n_cfg, dof, 3))
    world = np.empty((n_cfg, dof, 3))
    min_e = np.full(b_count, np.inf)
    worst = np.full(b_count, -1, dtype=np.int64)
    bound_e = np.full(b_count, np.nan)
    for b in range(b_count):
        for n in range(n_cfg):
            _chain_into(q[b, n], base, sin_part, cos_part, axes, acc[n], origins[n], world[n])
        centers = sphere_centers(acc, frame, local)                      # (N, S, 3)
        g_centers = sphere_centers(acc, g_frame, g_local)                # (N, G, 3)
        margin = np.zeros((n_cfg, s_count))
        _swept_margins(centers, arc_half, margin)
        best = np.inf
        found = False
        lower = np.inf
        done = False
        for n in range(n_cfg):
            if done:
                break
            for g in range(g_count):
                if done:
                    break
                g_margin = 0.0
                for a in range(g_start[g], g_start[g + 1]):
                    g_margin = max(g_margin, margin[n, members[a]])
                g_slack = g_radius[g] + g_margin + clearance[b]
                for o in range(per_item):
                    r = row0[b] + o
                    ddx = g_centers[n, g, 0] - table[r, 0]
                    ddy = g_centers[n, g, 1] - table[r, 1]
                    ddz = g_centers[n, g, 2] - table[r, 2]
                    d2 = ddx * ddx + ddy * ddy + ddz * ddz
                    reach = g_slack + bound[r] + buffer_m
                    if d2 >= reach * reach:
                        if not found:
                            lower = min(lower, np.sqrt(d2) - g_slack - bound[r])
                        continue
                    if found and np.sqrt(d2) - g_slack - bound[r] > best:
                        continue
                    for a in range(g_start[g], g_start[g + 1]):
                        s = members[a]
                        slack = margin[n, s] + radii[s] + clearance[b]
                        cx, cy, cz = centers[n, s, 0], centers[n, s, 1], centers[n, s, 2]
                        ddx = cx - table[r, 0]
                        ddy = cy - table[r, 1]
                        ddz = cz - table[r, 2]
                        d2 = ddx * ddx + ddy * ddy + ddz * ddz
                        reach = slack + bound[r] + buffer_m
                        if d2 >= reach * reach:
                            if not found:
                                lower = min(lower, np.sqrt(d2) - slack - bound[r])
                            continue
                        if found and np.sqrt(d2) - slack - bound[r] > best:
                            continue
                        found = True
                        sd, gx, gy, gz = _signed_distance(table, r, cx, cy, cz)
                        e = sd - slack
                        if e < best:
                            best = e
                            worst[b] = o
                    if best < stop_below:
                        done = True
                        break
        min_e[b] = best
        if not found:
            bound_e[b] = lower
    return min_e, worst, bound_e


@njit(cache=True, nogil=True)
def pick_postures(q, l1, count, separation, base, sin_part, cos_part, axes, frame, local, radii, members, g_start,
                  g_frame, g_local, g_radius, table, bound, r0, per_item, clearance, arc_half):
    """Of configurations q (K, D) (IK solutions with the hand on a goal): those whose arm keeps the
    clearance against the obstacle rows r0 .. r0 + per_item - 1 (min_excess of each alone, stopping at the
    first e < 0), nearest first by l1 (K,) (their joint-space distances to the posture they came from; a
    stable order), each differing by more than separation rad in some joint from every one chosen before
    it, at most count -> the chosen rows of q, in order (G,)."""
    k_count, dof = q.shape
    min_e, _, _ = min_excess(q.reshape(k_count, 1, dof), base, sin_part, cos_part, axes, frame, local, radii,
                             members, g_start, g_frame, g_local, g_radius, table, bound,
                             np.full(k_count, r0, dtype=np.int64), per_item, np.full(k_count, clearance), 0.0,
                             arc_half, 0.0)
    kept = np.flatnonzero(min_e >= 0)
    order = kept[np.argsort(l1[kept], kind="mergesort")]
    chosen = np.empty(min(count, order.shape[0]), dtype=np.int64)
    n_chosen = 0
    for a in range(order.shape[0]):
        if n_chosen == chosen.shape[0]:
            break
        qa = order[a]
        apart = True
        for c in range(n_chosen):
            qc = chosen[c]
            far = False
            for i in range(dof):
                if abs(q[qa, i] - q[qc, i]) > separation:
                    far = True
                    break
            if not far:
                apart = False
                break
        if apart:
            chosen[n_chosen] = qa
            n_chosen += 1
    return chosen[:n_chosen]


def warm_up() -> None:
    """Compile (or load from numba's cache) every kernel, on tiny inputs."""
    d = 2
    eye = np.broadcast_to(np.eye(4), (d, 4, 4)).copy()
    zero = np.zeros((d, 4, 4))
    axes = np.tile([0.0, 0.0, 1.0], (d, 1))
    acc, origins, world = joint_transforms(np.zeros((2, d)), eye, zero, zero, axes)
    frame = np.array([-1, 1])
    centers = sphere_centers(acc, frame, np.zeros((2, 3)))
    table = np.zeros((1, 17))
    table[0, 3], table[0, 7], table[0, 11], table[0, 15] = 1.0, 1.0, 1.0, 0.1
    bi, ni, si, oi, e, pts, normal, *_ = near_pairs(centers.reshape(1, 2, 2, 3), np.full(2, 0.05),
                                                    centers.reshape(1, 2, 2, 3), np.full(2, 0.05),
                                                    np.arange(2, dtype=np.int64), np.arange(3, dtype=np.int64), table,
                                                    np.array([0.1]), np.zeros(1, dtype=np.int64), 1, np.zeros(1),
                                                    1.0, 0.5)
    signed_distances(table, pts, np.zeros(len(pts), dtype=np.int64))
    distance_jacobians(bi, ni, si, pts, normal, frame, origins, world, 2, np.arange(len(bi)))
    cost_gradient(bi, ni, si, pts, normal, np.ones(len(bi)), frame, origins, world, 1, 2)
    collision_rows(bi, ni, oi, e, 0.0, 1, 1, 2, np.ones(1, dtype=np.bool_))
    within_limits(np.zeros((1, 2, d)), np.full(d, -1.0), np.ones(d))
    pick_postures(np.zeros((2, d)), np.zeros(2), 10, 0.3, eye, zero, zero, axes, frame, np.zeros((2, 3)),
                  np.full(2, 0.05), np.arange(2, dtype=np.int64), np.arange(3, dtype=np.int64), frame,
                  np.zeros((2, 3)), np.full(2, 0.05), table, np.array([0.1]), 0, 1, 0.01, 0.5)
    for stop in (-np.inf, 0.0):
        min_excess(np.zeros((1, 2, d)), eye, zero, zero, axes, frame, np.zeros((2, 3)), np.full(2, 0.05),
                   np.arange(2, dtype=np.int64), np.arange(3, dtype=np.int64), frame, np.zeros((2, 3)),
                   np.full(2, 0.05), table, np.array([0.1]), np.zeros(1, dtype=np.int64), 1, np.zeros(1), 1.0, 0.5,
                   stop)


@njit(cache=True, nogil=True)
def _limit_rows(xi, lower, upper, active):
    """atp.plan.constraints.limit_rows of one trajectory xi (T, D) (waypoints 1..T-1), empty unless active ->
    (t (R,), d (R,), residual (R,))."""
    t_count, dof = xi.shape
    count = 0
    if active:
        for side in range(2):
            for d in range(dof):
                run = False
                for t in range(1, t_count + 1):
                    out = t < t_count and (xi[t, d] > upper[d] if side == 0 else xi[t, d] < lower[d])
                    if out and not run:
                        count += 1
                    run = out
    rt = np.empty(count, dtype=np.int64)
    rd = np.empty(count, dtype=np.int64)
    rr = np.empty(count)
    k = 0
    if count:
        for side in range(2):
            for d in range(dof):
                bound = upper[d] if side == 0 else lower[d]
                worst_t = -1
                worst = 0.0
                for t in range(1, t_count + 1):
                    excess = 0.0
                    if t < t_count:
                        excess = xi[t, d] - upper[d] if side == 0 else lower[d] - xi[t, d]
                    if excess > 0:
                        if worst_t < 0 or excess > worst:
                            worst_t, worst = t, excess
                    elif worst_t >= 0:
                        rt[k], rd[k], rr[k] = worst_t, d, bound - xi[worst_t, d]
                        k += 1
                        worst_t = -1
    return rt, rd, rr


@njit(cache=True, nogil=True)
def within_limits(xi, lower, upper):
    """Whether every waypoint of each trajectory xi (B, T, D) is within [lower, upper] (D,) -> (B,) bool."""
    b_count, t_count, dof = xi.shape
    out = np.ones(b_count, dtype=np.bool_)
    for b in range(b_count):
        for t in range(t_count):
            for d in range(dof):
                if not (lower[d] <= xi[b, t, d] <= upper[d]):
                    out[b] = False
                    break
            if not out[b]:
                break
    return out


@njit(cache=True, nogil=True)
def _clip(step, limit):
    """Scale step (T, D) in place so that no joint changes by more than limit rad."""
    biggest = np.abs(step).max()
    if biggest > limit:
        step *= limit / biggest


@njit(cache=True, nogil=True)
def covariant_update(grad, kwt, chomp_step, chomp_max_step, row_t, row_w, row_r, row_count, xi, limit_rows, lower,
                     upper, crow, cb, cn, ce, jtv, n_offset, target, damping2, collision_damping, ebasis, egram, ekw,
                     max_step):
    """One iteration's change of B trajectories (B, T, D) (atp/plan/avoidance.py's module docstring):

        dxi_cost = -chomp_step K^-1 W^T grad   (scaled to at most chomp_max_step rad per joint)
        dxi = dxi_cost + K^-1 E^T (lam * w),  lam = (G + damping)^-1 (r - w . E dxi_cost)

    scaled to at most max_step rad. grad (B, N, D) the cost's gradient per configuration; kwt (T, N) =
    K^-1 W^T. The rows of track b: row_count[b] constraint rows row_t[b, :k] (waypoints), row_w[b, :k]
    (B, R, D), row_r[b, :k] (B, R) (damping2); with limit_rows[b], the joint-limit rows of xi[b] (B, T, D)
    (atp.plan.constraints.limit_rows: each run of waypoints past [lower, upper] of one joint pinned at the
    bound at its worst waypoint); then its collision rows: the pairs crow (C,) of track cb
    (C,) (grouped by track), configuration cn (C,), row index n_offset + cn into E, resid target - ce,
    weights jtv (C, D) (damping2 + collision_damping). E = ebasis (T + N + 1, T), egram = E K^-1 E^T,
    ekw = K^-1 E^T (T, T + N + 1)."""
    b_count, n_cfg, dof = grad.shape
    t_count = kwt.shape[0]
    out = np.zeros((b_count, t_count, dof))
    c = 0
    c_total = crow.shape[0]
    pushed_at = np.empty(n_cfg, dtype=np.int64)
    for b in range(b_count):
        step = out[b]
        # the configurations the cost pushes (the others' gradient rows are zero and change nothing)
        n_pushed = 0
        for n in range(n_cfg):
            for i in range(dof):
                if grad[b, n, i] != 0.0:
                    pushed_at[n_pushed] = n
                    n_pushed += 1
                    break
        for t in range(t_count):
            for a in range(n_pushed):
                n = pushed_at[a]
                k = kwt[t, n]
                if k != 0.0:
                    for i in range(dof):
                        step[t, i] -= chomp_step * k * grad[b, n, i]
        _clip(step, chomp_max_step)
        c0 = c
        while c < c_total and cb[c] == b:
            c += 1
        lim_t, lim_d, lim_r = _limit_rows(xi[b], lower, upper, limit_rows[b])
        k_rows = row_count[b] + lim_t.shape[0]
        r_count = k_rows + (c - c0)
        idx = np.empty(r_count, dtype=np.int64)
        w = np.zeros((r_count, dof))
        resid = np.empty(r_count)
        damp = np.full(r_count, damping2)
        for a in range(row_count[b]):
            idx[a] = row_t[b, a]
            w[a] = row_w[b, a]
            resid[a] = row_r[b, a]
        for a in range(lim_t.shape[0]):
            idx[row_count[b] + a] = lim_t[a]
            w[row_count[b] + a, lim_d[a]] = 1.0
            resid[row_count[b] + a] = lim_r[a]
        for a in range(c - c0):
            idx[k_rows + a] = n_offset + cn[c0 + a]
            w[k_rows + a] = jtv[c0 + a]
            resid[k_rows + a] = target - ce[c0 + a]
            damp[k_rows + a] += collision_damping
        for a in range(r_count):
            v = 0.0
            for t in range(t_count):
                e_at = ebasis[idx[a], t]
                if e_at != 0.0:
                    for i in range(dof):
                        v += e_at * step[t, i] * w[a, i]
            resid[a] -= v
        gram = np.empty((r_count, r_count))
        for a in range(r_count):
            for a2 in range(a, r_count):
                dot = 0.0
                for i in range(dof):
                    dot += w[a, i] * w[a2, i]
                gram[a, a2] = gram[a2, a] = egram[idx[a], idx[a2]] * dot
            gram[a, a] += damp[a]
        lam = np.empty(r_count)
        if r_count:
            _cholesky_solve(gram, resid, lam)
        for a in range(r_count):
            for t in range(t_count):
                f = ekw[t, idx[a]] * lam[a]
                if f != 0.0:
                    for i in range(dof):
                        step[t, i] += f * w[a, i]
        _clip(step, max_step)
    return out


@njit(cache=True, nogil=True)
def _orientation_rows(acc, origins, world, tail, goal, ori_target, mode, r_w, r_r, angle, b):
    """The hand orientation's rows of one track at its last configuration (acc (D, 4, 4), origins, world
    (D, 3)) into r_w[3:], r_r[3:] (chain._errors / _jacobian_into's rows 3..), its angle into angle[b] ->
    how many rows (3 whole, 2 axis)."""
    d = acc.shape[0]
    rows = 6 if mode == 1 else 5
    pos = np.empty(3)
    rot = np.empty((3, 3))
    err = np.empty(rows)
    basis = np.zeros((2, 3))
    jac = np.empty((rows, d))
    _ee(acc, tail, pos, rot)
    _, angle[b] = _pose_errors(pos, rot, goal, ori_target, mode, err, basis)
    _jacobian_into(pos, origins, world, mode, basis, jac)
    for r in range(3, rows):
        for i in range(d):
            r_w[r, i] = jac[r, i]
        r_r[r] = err[r]
    return rows - 3


@njit(cache=True, nogil=True)
def iterate(xi, w, row0, clearance, goal, pushed, limit_rows, polish, row_t, row_w, row_r, row_count, ori_mode,
            ori_target, base, sin_part, cos_part, axes, tail, frame, local, radii, members, g_start, g_frame, g_local,
            g_radius, table, bound, per_item, buffer_m, arc_half, chomp_step, chomp_max_step, lower, upper, target,
            damping, collision_damping, ebasis, egram, ekw, kwt, ramp, max_step):
    """One iteration of B tracks xi (B, T, D), checked at the configurations q_n = sum_t w[n, t] xi_t
    (w (N, T), the identity when N = T): their evaluation (near_pairs over the obstacle rows row0[b] ..,
    clearance (B,)), then their next values: the covariant
    update (covariant_update; the CHOMP cost on the tracks with pushed (B,); goal rows (the goal (B, 3),
    from this evaluation's end-effector frame) and the hand orientation's rows (ori_mode (B,) 0 none, 1
    whole, 2 axis, ori_target (B, 3, 3): chain.reach's target) for the tracks with row_count[b] == 0, else
    the given rows row_t, row_w, row_r (B, R[, D]) (via points); R >= 6 when an orientation is given;
    joint-limit rows with limit_rows (B,)), then, for the tracks with polish (B,), one goal step spread by
    ramp (T,) (goal_steps).
    -> (next xi (B, T, D), min_e (B,), worst (B,), bound_e (B,) as near_pairs; end_hit (B,): a pair of
    the last configuration with e < 0; goal_err (B,) m and the angle to the orientation target (B,) rad
    (0 without one), at xi)."""
    b_count, t_count, dof = xi.shape
    n_cfg = w.shape[0]
    if n_cfg == t_count:
        q = xi.copy().reshape(-1, dof)
    else:
        q = np.zeros((b_count * n_cfg, dof))
        for b in range(b_count):
            for n in range(n_cfg):
                for t in range(t_count):
                    if w[n, t] != 0.0:
                        for i in range(dof):
                            q[b * n_cfg + n, i] += w[n, t] * xi[b, t, i]
    acc, origins, world = joint_transforms(q, base, sin_part, cos_part, axes)
    centers = sphere_centers(acc, frame, local).reshape(b_count, n_cfg, frame.shape[0], 3)
    g_centers = sphere_centers(acc, g_frame, g_local).reshape(b_count, n_cfg, g_radius.shape[0], 3)
    bi, ni, si, oi, e, pts, normal, min_e, worst, bound_e = near_pairs(
        centers, radii, g_centers, g_radius, members, g_start, table, bound, row0, per_item, clearance, buffer_m,
        arc_half)
    end_hit = np.zeros(b_count, dtype=np.bool_)
    weight = np.zeros(e.shape[0])
    for k in range(e.shape[0]):
        if e[k] < 0 and ni[k] == n_cfg - 1:
            end_hit[bi[k]] = True
        if pushed[bi[k]]:
            # CHOMP's hinge: dc/de = -1 inside, (e - eps) / eps in the buffer
            weight[k] = -1.0 if e[k] < 0 else min((e[k] - buffer_m) / buffer_m, 0.0)
    last = np.arange(1, b_count + 1) * n_cfg - 1
    ee, jac = ee_position_jacobian(acc[last], origins[last], world[last], tail)
    goal_err = np.empty(b_count)
    angle = np.zeros(b_count)
    r_t = row_t.copy()
    r_w = row_w.copy()
    r_r = row_r.copy()
    count = row_count.copy()
    for b in range(b_count):
        d2 = 0.0
        for r in range(3):
            dx = goal[b, r] - ee[b, r]
            d2 += dx * dx
            if row_count[b] == 0:
                r_t[b, r] = t_count - 1
                r_w[b, r] = jac[b, r]
                r_r[b, r] = dx
        goal_err[b] = np.sqrt(d2)
        if row_count[b] == 0:
            count[b] = 3
            if ori_mode[b] > 0:
                extra = _orientation_rows(acc[last[b]], origins[last[b]], world[last[b]], tail, goal[b], ori_target[b],
                                          ori_mode[b], r_w[b], r_r[b], angle, b)
                for r in range(3, 3 + extra):
                    r_t[b, r] = t_count - 1
                count[b] = 3 + extra
    grad = cost_gradient(bi, ni, si, pts, normal, weight, frame, origins, world, b_count, n_cfg)
    crow = collision_rows(bi, ni, oi, e, target, b_count, per_item, n_cfg, np.ones(b_count, dtype=np.bool_))
    jtv = distance_jacobians(bi, ni, si, pts, normal, frame, origins, world, n_cfg, crow)
    step = covariant_update(grad, kwt, chomp_step, chomp_max_step, r_t, r_w, r_r, count, xi, limit_rows, lower, upper,
                            crow, bi[crow], ni[crow], e[crow], jtv, t_count, target, damping * damping,
                            collision_damping, ebasis, egram, ekw, max_step)
    out = xi + step
    ends = np.empty((b_count, dof))
    goals = np.empty((b_count, 3))
    for b in range(b_count):
        ends[b] = out[b, t_count - 1]
        goals[b] = goal[b]
    dq = goal_steps(ends, goals, damping, base, sin_part, cos_part, axes, tail)
    for b in range(b_count):
        if polish[b]:
            for t in range(t_count):
                for i in range(dof):
                    out[b, t, i] += ramp[t] * dq[b, i]
    return out, min_e, worst, bound_e, end_hit, goal_err, angle

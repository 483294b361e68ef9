"""Collision-free projection: the CHOMP obstacle cost and linearised clearance constraints, combined with
the constraint projection of atp/projection.py.

The arm is its sphere model (atp/arm_spheres.py), checked along the swept motion: every waypoint and
SUBSAMPLES - 1 configurations between each two (joint-space linear interpolation, what the simulator's
spline follows to ~1e-4 rad for these plans), N = (T - 1) SUBSAMPLES + 1 configurations in all,
q_n = sum_t W[n, t] xi_t. For sphere s at configuration n and obstacle o, the excess clearance is

    e = sd_o(c_s(q_n)) - rho_s - clearance - m_ns,   m_ns = ARC_FACTOR * max(adjacent chords of c_s) / 2

and e >= 0 everywhere certifies the whole motion: between two samples a centre travels at most the arc
A (~ the chord), and sd is 1-Lipschitz, so no point of the interval comes closer than min(d) - A/2.

One iteration, from the covariant projection's update (start fixed, A = K (x) I):

    dxi_cost = -eta A^-1 grad F,    F = sum_{n, s} c(e_ns)  (CHOMP's hinge: -e + eps/2 below 0,
                                                             (e - eps)^2 / (2 eps) up to eps)
    dxi = dxi_cost + A^-1 C^T (C A^-1 C^T)^-1 (r - C dxi_cost)

with rows C for the goal, held orientation, via points, active joint limits (as in projection.py) and,
for each obstacle and each run of configurations inside it, the deepest pair pinned at e = target
(`n^T J_s(q_n) sum_t W[n, t] dxi_t = target - e`). The cost pushes every sphere in the buffer zone out
at once, smoothly; the rows guarantee that penetrations shrink at Gauss-Newton speed while the goal
and the other constraints hold. A trajectory is returned only when, evaluated as it is returned, the
goal, orientation, via points and limits are within tolerance and every e >= 0.

Shapes: xi (B, T, D) rad; N configurations; S spheres; O obstacles (padded per batch).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from atp.arm_spheres import ArmGeometryError, ArmSpheres, arm_spheres
from atp.errors import InfeasibleConstraintsError, UnreachableGoalError
from atp.kinematics import Robot
from atp.metric import metric
from atp.obstacles import PackedObstacles, pack, signed_distance
from atp.projection import PSEUDO_INVERSE_DAMPING, Rows, constraint_rows

# Configurations checked per waypoint interval: 1 checks the waypoints with each sphere swept over half
# the chord to its neighbours (measured on 60 one-obstacle scenes: 57 plans against 58 with 2, in 0.7x
# the time).
SUBSAMPLES = 1
ARC_FACTOR = 1.01               # arc length / chord of a sphere centre between two samples, bounded
BUFFER_M = 0.03                 # CHOMP's epsilon: the cost acts this far beyond the clearance
TARGET_M = 0.003                # a pinned penetration is pushed to this excess clearance
CHOMP_STEP = 0.01               # eta, rad^2 / m: the cost's covariant gradient step
CHOMP_MAX_STEP_RAD = 0.05       # the cost step's largest joint change
MAX_ITERATIONS = 40             # of the first track
# Added to the diagonal of the collision rows' Gram matrix (m^2): rows that fight each other (an arm
# between two obstacles) give a compromise instead of a huge step (measured: 25 % faster, as many found).
COLLISION_DAMPING = 1e-3
RESTART_AFTER = 10              # iterations of the first track before restarts join it
RESTARTS = 8
RESTART_BUDGET = 25             # iterations of each restart
RESTART_SCALES_RAD = (0.3, 0.6, 1.0)
RESTART_SEED = 0
MAX_STEP_RAD = 0.4             # trust region: the largest joint change of one iteration


@dataclass
class AvoidanceResult:
    """positions (T, D); min_clearance_m: the smallest certified distance of the arm model to any
    obstacle over the motion (m); worst: index into the item's obstacles of the closest one."""

    positions: np.ndarray
    success: bool
    iterations: int
    min_clearance_m: float
    worst: int
    goal_error_m: float
    via_errors: list[float] = field(default_factory=list)
    reason: str = ""


@lru_cache(maxsize=8)
def interpolation(num_waypoints: int, subsamples: int = SUBSAMPLES) -> np.ndarray:
    """W (N, T): configuration n = sum_t W[n, t] xi_t, N = (T - 1) subsamples + 1."""
    t = num_waypoints
    n = (t - 1) * subsamples + 1
    w = np.zeros((n, t))
    for i in range(n):
        seg, k = divmod(i, subsamples)
        if seg == t - 1:
            w[i, t - 1] = 1.0
        else:
            f = k / subsamples
            w[i, seg], w[i, seg + 1] = 1.0 - f, f
    w.setflags(write=False)
    return w


@dataclass
class Contacts:
    """The near pairs of one evaluation of a batch. Each pair k: item b, configuration n, sphere s,
    obstacle o (index into the item's obstacles); e (m), unit gradient of sd (3,), jtv (D,) = J_s^T grad."""

    b: np.ndarray
    n: np.ndarray
    s: np.ndarray
    o: np.ndarray
    e: np.ndarray
    jtv: np.ndarray
    min_e: np.ndarray          # (B,) smallest e of the item (inf if nothing near)
    worst: np.ndarray          # (B,) obstacle of the smallest e (-1 if nothing near)
    bound_e: np.ndarray        # (B,) when nothing is near: a lower bound of every e (bounding spheres, >= buffer)


@dataclass(frozen=True)
class BatchObstacles:
    """The obstacles of B items, padded to O each: packed (B O rows; item b's obstacle o is row b O + o),
    center (B, O, 3), bound (B, O)."""

    packed: PackedObstacles
    center: np.ndarray
    bound: np.ndarray

    @classmethod
    def of(cls, obstacles: list) -> "BatchObstacles":
        pad = max(1, max(len(o) for o in obstacles))
        items = [pack(o, pad_to=pad) for o in obstacles]
        packed = PackedObstacles(*(np.concatenate([getattr(o, f) for o in items]) for f in
                                   ("center", "rot", "half", "rounding", "cylinder", "bound")))
        return cls(packed, packed.center.reshape(len(items), pad, 3), packed.bound.reshape(len(items), pad))

    @property
    def per_item(self) -> int:
        return self.bound.shape[1]


def evaluate(robot: Robot, arm: ArmSpheres, obstacles: BatchObstacles, items: np.ndarray, clearance: np.ndarray,
             xi: np.ndarray, buffer_m: float = BUFFER_M, subsamples: int | None = None,
             with_jacobian: bool = True) -> Contacts:
    """The pairs with e < buffer_m over the swept motion of xi (B, T, D), the trajectories of the batch's
    items (B,) (indices into `obstacles`); clearance (B,) m."""
    b, t_count, dof = xi.shape
    w = interpolation(t_count, subsamples or SUBSAMPLES)
    q = w @ xi                                                            # (B, N, D)
    n_cfg = q.shape[1]
    acc = robot.chain.joint_transforms(q.reshape(-1, dof))                # (B N, D, 4, 4)
    centers = arm.world_centers(acc).reshape(b, n_cfg, arm.count, 3)      # (B, N, S, 3)
    step = np.diff(centers, axis=1)
    chord = np.sqrt((step * step).sum(axis=-1)) * (ARC_FACTOR / 2)       # (B, N - 1, S)
    margin = np.zeros((b, n_cfg, arm.count))
    if n_cfg > 1:
        margin[:, 0] = chord[:, 0]
        margin[:, -1] = chord[:, -1]
        np.maximum(chord[:, 1:], chord[:, :-1], out=margin[:, 1:-1])
    # Broad phase: e >= |c - o| - bound_o - slack (bounding spheres). Squared distances by one product
    # per item, |c|^2 + |o|^2 - 2 c.o, instead of a (B, N, S, O, 3) difference array.
    o_center = obstacles.center[items]                                    # (B, O, 3)
    o_bound = obstacles.bound[items]                                      # (B, O)
    slack = margin + arm.radii + clearance[:, None, None]                 # (B, N, S)
    flat = centers.reshape(b, -1, 3)
    d2 = ((flat * flat).sum(-1)[:, :, None] + (o_center * o_center).sum(-1)[:, None, :]
          - 2.0 * flat @ np.swapaxes(o_center, 1, 2)).reshape(b, n_cfg, arm.count, -1)
    reach = slack[..., None] + o_bound[:, None, None, :] + buffer_m       # near when |c - o| < reach
    bi, ni, si, oi = np.nonzero(d2 < reach * reach)
    min_e = np.full(b, np.inf)
    worst = np.full(b, -1)
    bound_e = np.full(b, np.nan)
    near_any = np.zeros(b, dtype=bool)
    near_any[bi] = True
    far = np.flatnonzero(~near_any)
    if len(far):
        lower = np.sqrt(np.maximum(d2[far], 0.0)) - reach[far] + buffer_m
        bound_e[far] = lower.reshape(len(far), -1).min(axis=1)
    if len(bi) == 0:
        return Contacts(bi, ni, si, oi, np.zeros(0), np.zeros((0, dof)), min_e, worst, bound_e)
    pts = centers[bi, ni, si]
    sd, grad = signed_distance(obstacles.packed, pts, items[bi] * obstacles.per_item + oi, with_gradient=with_jacobian)
    e = sd - slack[bi, ni, si]
    if b == 1:
        k = int(np.argmin(e))
        min_e[0], worst[0] = e[k], oi[k]
    else:
        np.minimum.at(min_e, bi, e)
        hit = np.flatnonzero(e == min_e[bi])
        worst[bi[hit]] = oi[hit]
    jtv = np.zeros((len(bi), dof))
    if with_jacobian:
        flat = bi * n_cfg + ni
        world_axes = (acc[..., :3, :3] @ robot.chain.axes[None, :, :, None])[..., 0]   # (B N, D, 3)
        axes = world_axes[flat]                                           # (K, D, 3)
        origins = np.ascontiguousarray(acc[..., :3, 3])[flat]             # (K, D, 3)
        ax, ay, az = axes[..., 0], axes[..., 1], axes[..., 2]
        lx, ly, lz = (pts[:, None, i] - origins[..., i] for i in range(3))
        gx, gy, gz = (grad[:, None, i] for i in range(3))
        # (a_i x (c - o_i)) . g for the joints before the sphere's frame, 0 after.
        jtv = (ay * lz - az * ly) * gx + (az * lx - ax * lz) * gy + (ax * ly - ay * lx) * gz
        jtv[np.arange(dof)[None, :] > arm.joint[si][:, None]] = 0.0
    return Contacts(bi, ni, si, oi, e, jtv, min_e, worst, bound_e)


def chomp_cost_gradient(e: np.ndarray, buffer_m: float = BUFFER_M) -> np.ndarray:
    """dc/de of CHOMP's obstacle cost at excess clearances e (K,): -1 inside, (e - eps) / eps in the buffer."""
    return np.where(e < 0, -1.0, np.minimum((e - buffer_m) / buffer_m, 0.0))


def chomp_cost(e: np.ndarray, buffer_m: float = BUFFER_M) -> np.ndarray:
    return np.where(e < 0, -e + buffer_m / 2, np.where(e < buffer_m, (e - buffer_m) ** 2 / (2 * buffer_m), 0.0))


def _solve_weighted(kinv: np.ndarray, wt: np.ndarray, wd: np.ndarray, resid: np.ndarray,
                    damping: np.ndarray | float = PSEUDO_INVERSE_DAMPING**2) -> np.ndarray:
    """Smallest-M-norm dxi (T, D) with sum_t wt[a, t] wd[a] . dxi_t = resid[a] for every row a.
    wt (R, T) time weights, wd (R, D) joint directions, resid (R,)."""
    kw = kinv @ wt.T                                                     # (T, R)
    gram = (wt @ kw) * (wd @ wd.T)
    gram[np.diag_indices_from(gram)] += damping
    lam = np.linalg.solve(gram, resid)
    return kw @ (lam[:, None] * wd)


def _collision_rows(c: Contacts, item: int, w: np.ndarray, target: float):
    """For each obstacle and each run of consecutive configurations where it is closer than the target
    (penetrated, or about to be: an active set with a margin, so that a pair just pushed out is held out
    while the other constraints are met), the deepest pair -> (time weights (R, T), directions (R, D),
    residuals (R,))."""
    sel = np.flatnonzero((c.b == item) & (c.e < target))
    if len(sel) == 0:
        return np.zeros((0, w.shape[1])), np.zeros((0, c.jtv.shape[1])), np.zeros(0)
    o, n, e = c.o[sel], c.n[sel], c.e[sel]
    order = np.lexsort((n, o))
    o, n, e, sel = o[order], n[order], e[order], sel[order]
    # a new run starts at a new obstacle or after a gap of configurations
    new_run = np.ones(len(sel), dtype=bool)
    new_run[1:] = (o[1:] != o[:-1]) | (n[1:] - n[:-1] > 1)
    run = np.cumsum(new_run)
    deepest = np.lexsort((e, run))
    first = np.ones(len(sel), dtype=bool)
    first[1:] = run[deepest][1:] != run[deepest][:-1]
    rows = sel[deepest[first]]
    return w[c.n[rows]], c.jtv[rows], target - c.e[rows]


def restart_seeds(xi: np.ndarray, count: int, seed: int = RESTART_SEED) -> np.ndarray:
    """count starting trajectories around xi (T, D): smooth STOMP noise (covariance (M^T M)^+ scaled to
    a largest entry of 1, times RESTART_SCALES_RAD in turn), faded in and out so the start and the goal
    waypoint stay where they are. Deterministic. -> (count, T, D)."""
    t_count, dof = xi.shape
    rng = np.random.default_rng(seed)
    factor = metric(t_count).stomp_factor
    phase = np.linspace(0.0, 1.0, t_count)
    fade = (4 * phase * (1 - phase))[:, None]
    out = np.empty((count, t_count, dof))
    for k in range(count):
        noise = factor @ rng.standard_normal((t_count, dof))
        out[k] = xi + RESTART_SCALES_RAD[k % len(RESTART_SCALES_RAD)] * fade * noise
    return out


@dataclass
class _Track:
    """One trajectory being made collision-free for item `item` (the first from the projected plan, then
    restarts)."""

    item: int
    xi: np.ndarray
    iterations: int = 0
    budget: int = MAX_ITERATIONS


def avoid(robot: Robot, arm: ArmSpheres, xi: np.ndarray, goal: np.ndarray, constraints: list, obstacles: list,
          clearance: np.ndarray, vias: list, goal_tolerance_m: float, joint_limit_margin_rad: float,
          max_iterations: int = MAX_ITERATIONS, restarts: int = RESTARTS) -> list[AvoidanceResult]:
    """Make each trajectory of xi (B, T, D) (already projected onto its constraints) collision-free
    against its obstacles (a list of Obstacle per item), keeping goal (B, 3), constraints (projection.
    Constraints per item) and vias (per item: (t, kind, target, tol)) met. Never raises for an item.

    Every item starts from its own trajectory; one that is not clear after RESTART_AFTER iterations
    gets `restarts` more starts around it (restart_seeds), all iterated together in one batch with the
    other items' tracks, each for at most RESTART_BUDGET iterations; the first track to come out clear
    is the item's result."""
    b, t_count, dof = xi.shape
    xi = np.array(xi, dtype=np.float64)
    batch = BatchObstacles.of(obstacles)
    w = interpolation(t_count, SUBSAMPLES)
    kinv = metric(t_count).m_pinv
    eye = np.eye(dof)
    ramp = metric(t_count).goal_ramp() / metric(t_count).goal_ramp()[-1]
    targets = [robot.fk_pose(xi[i, -1])[:3, :3] if constraints[i].hold_orientation else None for i in range(b)]
    results: list[AvoidanceResult | None] = [None] * b
    best: list[tuple[float, np.ndarray, int, int] | None] = [None] * b
    tracks = [_Track(i, xi[i].copy(), budget=max_iterations if restarts == 0 else RESTART_AFTER) for i in range(b)]
    restarted = np.zeros(b, dtype=bool)
    total = np.zeros(b, dtype=int)
    while tracks:
        items = np.array([tr.item for tr in tracks])
        c = evaluate(robot, arm, batch, items, clearance[items], np.stack([tr.xi for tr in tracks]))
        keep = []
        for j, tr in enumerate(tracks):
            i = tr.item
            if results[i] is not None:
                continue
            total[i] += 1
            rows = constraint_rows(robot, tr.xi, goal[i], constraints[i], targets[i], vias[i], goal_tolerance_m,
                                   joint_limit_margin_rad, eye)
            ok, goal_err, via_err = rows.ok, rows.goal_error_m, rows.via_errors
            min_e = float(c.min_e[j])
            if ok and (best[i] is None or min_e > best[i][0]):
                best[i] = (min_e, tr.xi.copy(), int(c.worst[j]), goal_err)
            if ok and min_e >= 0:
                results[i] = AvoidanceResult(tr.xi.copy(), True, int(total[i]) - 1,
                                             _clearance_value(min_e, float(c.bound_e[j]), clearance[i]),
                                             int(c.worst[j]), goal_err, via_err)
                continue
            if tr.iterations >= tr.budget:
                if not restarted[i] and restarts > 0:
                    restarted[i] = True
                    # the first track goes on, and the restarts join it
                    tr.budget = max_iterations
                    for x in restart_seeds(tr.xi, restarts, seed=RESTART_SEED + i):
                        keep.append(_Track(i, x, budget=RESTART_BUDGET))
                else:
                    continue
            tr.xi = tr.xi + _step(c, j, w, kinv, rows, t_count, dof)
            if not vias[i] and targets[i] is None:
                _polish_goal(robot, tr.xi, goal[i], ramp)
            tr.iterations += 1
            keep.append(tr)
        tracks = [tr for tr in keep if results[tr.item] is None]
    for i in range(b):
        if results[i] is None:
            bm, bx, bw, ge = best[i] if best[i] is not None else (-np.inf, xi[i].copy(), -1, np.nan)
            results[i] = AvoidanceResult(bx, False, int(total[i]), _clearance_value(bm, np.inf, clearance[i]), bw,
                                         ge, [], reason="no collision-free motion found")
    return results  # type: ignore[return-value]


def _step(c: Contacts, j: int, w: np.ndarray, kinv: np.ndarray, rows: Rows, t_count: int, dof: int) -> np.ndarray:
    """One update (T, D) of track j: the CHOMP cost's covariant gradient step, corrected to meet the
    constraint rows and the collision rows."""
    mine = c.b == j
    grad = np.zeros((t_count, dof))
    if mine.any():
        g_cfg = np.zeros((w.shape[0], dof))
        np.add.at(g_cfg, c.n[mine], chomp_cost_gradient(c.e[mine])[:, None] * c.jtv[mine])
        grad = w.T @ g_cfg
    step = -CHOMP_STEP * (kinv @ grad)
    biggest = np.abs(step).max()
    if biggest > CHOMP_MAX_STEP_RAD:
        step *= CHOMP_MAX_STEP_RAD / biggest
    ct, cd, cr = _collision_rows(c, j, w, TARGET_M)
    wt = np.concatenate([_one_hot(rows.t, t_count), ct])
    wd = np.concatenate([rows.w, cd])
    r = np.concatenate([rows.resid, cr])
    if len(r):
        r = r - np.einsum("rt,rd,td->r", wt, wd, step)
        damp = np.full(len(r), PSEUDO_INVERSE_DAMPING**2)
        damp[len(rows.resid):] += COLLISION_DAMPING
        step = step + _solve_weighted(kinv, wt, wd, r, damp)
    biggest = np.abs(step).max()
    if biggest > MAX_STEP_RAD:
        step *= MAX_STEP_RAD / biggest
    return step


def _polish_goal(robot: Robot, xi: np.ndarray, goal: np.ndarray, ramp: np.ndarray) -> None:
    """One goal-only Gauss-Newton step on xi (T, D) in place (projection.py's ramp update): the
    linearised step leaves the goal ~1e-4 m off after a large move; this takes it to ~1e-8 m for the
    price of one FK, instead of another collision evaluation."""
    pose, jac = robot.fk_and_jacobian(xi[-1:])
    dx = goal - pose[0, :3, 3]
    jp = jac[0, :3]
    dq = jp.T @ np.linalg.solve(jp @ jp.T + PSEUDO_INVERSE_DAMPING**2 * np.eye(3), dx)
    xi += ramp[:, None] * dq[None, :]


def _clearance_value(min_e: float, bound_e: float, clearance: float) -> float:
    """The certified smallest distance (m): from the smallest excess clearance of the near pairs, or
    from the bounding-sphere bound when nothing came near."""
    return float((min_e if np.isfinite(min_e) else bound_e) + clearance)


def _one_hot(rows_t: np.ndarray, t_count: int) -> np.ndarray:
    out = np.zeros((len(rows_t), t_count))
    out[np.arange(len(rows_t)), rows_t] = 1.0
    return out



@dataclass
class ObstacleOutcome:
    """One item of avoid_obstacles: the trajectory (T, D), its certified smallest distance to the
    obstacles (m), the iterations taken, and the error if it is refused."""

    positions: np.ndarray
    min_clearance_m: float | None
    iterations: int
    error: Exception | None
    goal_error_m: float = float("nan")
    via_errors: list[float] = field(default_factory=list)


def goal_inside(obstacles, goal: np.ndarray, clearance: float) -> int | None:
    """Index of the first obstacle whose clearance zone holds the goal point (3,), or None."""
    packed = pack(obstacles)
    sd, _ = signed_distance(packed, np.broadcast_to(goal, (len(obstacles), 3)), np.arange(len(obstacles)),
                            with_gradient=False)
    inside = np.flatnonzero(sd < clearance)
    return int(inside[0]) if len(inside) else None


def certified_clearance(robot: Robot, arm: ArmSpheres, xi: np.ndarray, obstacles: list, clearance: np.ndarray,
                        buffer_m: float = BUFFER_M) -> tuple[np.ndarray, np.ndarray]:
    """For trajectories xi (B, T, D) (B = 1 for a single configuration row too) -> (the certified smallest
    distance to any obstacle over the motion (B,) m, the closest obstacle (B,), -1 if none near)."""
    batch = BatchObstacles.of(obstacles)
    c = evaluate(robot, arm, batch, np.arange(len(obstacles)), clearance, xi, buffer_m=buffer_m, with_jacobian=False)
    return np.where(np.isfinite(c.min_e), c.min_e + clearance, c.bound_e + clearance), c.worst


def avoid_obstacles(robot: Robot, xi: np.ndarray, goal: np.ndarray, constraints: list, vias: list,
                    cfg) -> list[ObstacleOutcome]:
    """The obstacle stage of projection.project for trajectories xi (B, T, D) that meet their other
    constraints: refuses goals inside an obstacle (UnreachableGoalError) and starts in collision
    (InfeasibleConstraintsError naming the obstacle), makes the rest collision-free or refuses them
    with the penetration left and the obstacle's field."""
    b = xi.shape[0]
    out: list[ObstacleOutcome | None] = [None] * b
    try:
        arm = arm_spheres(robot)
    except ArmGeometryError as e:
        return [ObstacleOutcome(xi[i], None, 0, e) for i in range(b)]
    clearance = np.array([c.clearance_m for c in constraints], dtype=np.float64)
    todo = []
    for i, cons in enumerate(constraints):
        obs = list(cons.obstacles)
        k = goal_inside(obs, goal[i], clearance[i])
        if k is not None:
            out[i] = ObstacleOutcome(xi[i], None, 0, UnreachableGoalError(
                f"the goal {np.round(goal[i], 4).tolist()} is within {clearance[i]:.3f} m of obstacle "
                f"{obs[k].label}: the hand cannot reach it", best_distance_m=None, field="goal"))
            continue
        start_clear, worst = certified_clearance(robot, arm, xi[i, :1][None], [obs], clearance[i:i + 1])
        if start_clear[0] < clearance[i]:
            o = obs[int(worst[0])]
            out[i] = ObstacleOutcome(xi[i], float(start_clear[0]), 0, InfeasibleConstraintsError(
                f"the start configuration is {start_clear[0]:.3f} m from obstacle {o.label} (clearance "
                f"{clearance[i]:.3f} m): no motion from there is collision-free",
                best_distance_m=float(clearance[i] - start_clear[0]), field=o.field))
            continue
        todo.append(i)
    if todo:
        res = avoid(robot, arm, xi[todo], goal[todo], [constraints[i] for i in todo],
                    [list(constraints[i].obstacles) for i in todo], clearance[todo], [vias[i] for i in todo],
                    cfg.goal_tolerance_m, cfg.joint_limit_margin_rad)
        for i, r in zip(todo, res):
            obs = constraints[i].obstacles
            err = None
            if not r.success:
                o = obs[r.worst] if r.worst >= 0 else None
                pen = max(0.0, clearance[i] - r.min_clearance_m)
                err = InfeasibleConstraintsError(
                    f"no collision-free motion found in {r.iterations} iterations: the arm stays "
                    f"{pen * 1000:.1f} mm inside the clearance ({clearance[i]:.3f} m) of obstacle "
                    f"{o.label if o else '?'}", best_distance_m=pen, field=o.field if o else "constraints.obstacles")
            out[i] = ObstacleOutcome(r.positions, r.min_clearance_m, r.iterations, err, r.goal_error_m, r.via_errors)
    return out  # type: ignore[return-value]

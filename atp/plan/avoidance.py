"""Collision-free projection: the CHOMP obstacle cost and linearised clearance constraints, combined with
the constraint rows of atp/plan/constraints.py, certified by atp/plan/clearance.py.

One iteration, from the covariant projection's update (start fixed, A = K (x) I):

    dxi_cost = -eta A^-1 grad F,    F = sum_{n, s} c(e_ns)  (CHOMP's hinge: -e + eps/2 below 0,
                                                             (e - eps)^2 / (2 eps) up to eps)
    dxi = dxi_cost + A^-1 C^T (C A^-1 C^T)^-1 (r - C dxi_cost)

with rows C for the goal, held orientation, via points, active joint limits and, for each obstacle and
each run of configurations inside it, the deepest pair pinned at e = target
(`n^T J_s(q_n) sum_t W[n, t] dxi_t = target - e`), e the excess clearance of atp/plan/clearance.py. The
cost pushes every sphere in the buffer zone out at once, smoothly; the rows guarantee that penetrations
shrink at Gauss-Newton speed while the goal and the other constraints hold. A trajectory is returned only
when, evaluated as it is returned, the goal, orientation, via points and limits are within tolerance and
every e >= 0.

Several trajectories (tracks) per item are iterated together in one batch, in stages (see `avoid`): the
item's own; when that is stuck, the same motion bent onto other final postures of the arm at the goal;
smooth-noise restarts; as a last resort a sampling-based path; for an item that would still be refused,
one escalation. The starts of those tracks are atp/plan/starts.py's.

The inner loop (the evaluation's near pairs and signed distances, the cost gradient, the collision and
joint-limit rows, the covariant update, the goal polish) runs in one compiled kernel per iteration
(atp/kernels/collision.py, spread over the cores by atp/kernels/parallel.py); this module keeps the
bookkeeping of tracks and stages. `warm_up` compiles the kernels ahead of a first request.

Shapes: xi (B, T, D) rad; N configurations; S spheres; O obstacles (padded per batch).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from atp.errors import InfeasibleConstraintsError, UnreachableGoalError
from atp.kernels import chain as chain_kernels
from atp.kernels import collision as kernels
from atp.kernels import parallel as parallel_kernels
from atp.kernels import timing as timing_kernels
from atp.metric import metric
from atp.plan.clearance import (ARC_FACTOR, BUFFER_M, SUBSAMPLES, BatchObstacles, clearance_value, excess,
                                fine_excess, interpolation)
from atp.plan.constraints import (PSEUDO_INVERSE_DAMPING, Constraints, ProjectionConfig, Rows, constraint_rows,
                                  hand_orientation)
from atp.plan.obstacles import Obstacle
from atp.plan.starts import (ESCALATION_EXTENSIONS, ESCALATION_IK_SEEDS, RESTART_SEED, SAMPLED_EXTENSIONS,
                             Escalation, bent_motions, escalated_start, restart_seeds, sampled_start, unit_ramp)
from atp.robot.kinematics import Robot
from atp.robot.spheres import ArmGeometryError, ArmSpheres, arm_spheres

TARGET_M = 0.003                # a pinned penetration is pushed to this excess clearance
CHOMP_STEP = 0.01               # eta, rad^2 / m: the cost's covariant gradient step
CHOMP_MAX_STEP_RAD = 0.05       # the cost step's largest joint change
MAX_STEP_RAD = 0.4              # trust region: the largest joint change of one iteration
# Added to the diagonal of the collision rows' Gram matrix (m^2): rows that fight each other (an arm
# between two obstacles) give a compromise instead of a huge step (measured: 25 % faster, as many found).
COLLISION_DAMPING = 1e-3
MAX_ITERATIONS = 40             # of the first track
# The stages (docs/decisions.md has the measurements behind each figure):
GOAL_POSTURE_AFTER = 1          # the own track's lone iterations before the bent motions are made
BEND_AHEAD = True               # made from the trajectory the last lone iteration makes, joining the next
RESTART_AFTER = 10              # the own track's iterations before the restarts join it
RESTARTS = 8
RESTART_BUDGET = 25             # iterations of each restart and each bent motion
ESCALATION_ITERATIONS = 40      # of the escalation's track
# When another track of an item comes out clear while the item's own track is closing in (its smallest
# excess rose in its last iteration, and would be >= 0 after the next at HOLD_RATE_FACTOR times that rate,
# or is within HOLD_WITHIN_M m of it), the own track gets HOLD_ITERATIONS more iterations (0: no hold): its
# plan if it comes clear in them, else the other one. It keeps more plans the decoded motion itself.
HOLD_ITERATIONS = 1
HOLD_RATE_FACTOR = 2.0
HOLD_WITHIN_M = 0.03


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
    start: str = ""            # what the track that came out clear started from: one of TRACK_KINDS
    escalation: "Escalation | None" = None     # the escalation's findings, if it ran


# What a track starts from: the item's own trajectory, that trajectory bent onto another final posture
# by the goal ramp, smooth noise around the first track, a sampling-based path (atp/plan/sampling.py).
TRACK_KINDS = ("decoded", "other_final_posture", "restart", "sampled")


_WARM: set[str] = set()


def warm_up(robot: Robot | None = None) -> None:
    """Compile the numba kernels, or load them from numba's on-disk cache, once per process (measured
    here: ~0.25 s from the cache, ~6-10 s to compile after a fresh install), so that no request pays for
    it: each kernel on tiny inputs, and, given a robot with collision geometry, tiny avoidances of one and
    of two trajectories at its home posture against a far obstacle, which compile the iteration kernel
    (serial, and over the threads: atp/kernels/parallel.py) for the argument types a real request passes
    (numba compiles one version per type signature)."""
    if "kernels" not in _WARM:
        chain_kernels.warm_up()
        kernels.warm_up()
        parallel_kernels.warm_up()
        timing_kernels.warm_up()
        _WARM.add("kernels")
    if robot is None or "iterate" in _WARM:
        return
    try:
        arm_spheres(robot)
    except ArmGeometryError:
        return
    far = Constraints(obstacles=(Obstacle("sphere", (1e3, 1e3, 1e3), radius=0.1, name="warm-up"),))
    for tracks in (1, 2):
        xi = np.tile(np.asarray(robot.home, dtype=np.float64), (tracks, 4, 1))
        avoid_obstacles(robot, xi, robot.fk(xi[:, -1]), [far] * tracks, [[]] * tracks, ProjectionConfig())
    _WARM.add("iterate")


@lru_cache(maxsize=8)
def _row_basis(num_waypoints: int, subsamples: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The time weights a row can have, as rows of one matrix E (T + N + 1, T): a waypoint's (one-hot,
    rows 0..T-1), a configuration's (W, rows T..T+N-1), none (the last: padding). -> (E, E K^-1 E^T,
    K^-1 E^T, and K^-1 W^T (T, N) for the cost step)."""
    w = interpolation(num_waypoints, subsamples)
    kinv = metric(num_waypoints).m_pinv
    e = np.concatenate([np.eye(num_waypoints), w, np.zeros((1, num_waypoints))])
    out = (e, e @ kinv @ e.T, kinv @ e.T, kinv @ w.T)
    for a in out:
        a.setflags(write=False)
    return out


@dataclass
class _Tracks:
    """The trajectories being made collision-free, together: xi (B, T, D), the item each is for (B,), its
    iterations so far and budget (B,), and its kind (B,) (index into TRACK_KINDS; 0: an item's first)."""

    xi: np.ndarray
    item: np.ndarray
    iterations: np.ndarray
    budget: np.ndarray
    kind: np.ndarray

    FIELDS = ("xi", "item", "iterations", "budget", "kind")

    def take(self, keep: np.ndarray) -> "_Tracks":
        return _Tracks(*(getattr(self, f)[keep] for f in _Tracks.FIELDS))

    @staticmethod
    def join(parts: list["_Tracks"]) -> "_Tracks":
        return _Tracks(*(np.concatenate([getattr(p, f) for p in parts]) for f in _Tracks.FIELDS))

    @staticmethod
    def new(xi: np.ndarray, item: int, budget: int, kind) -> "_Tracks":
        k = len(xi)
        return _Tracks(np.array(xi, dtype=np.float64), np.full(k, item), np.zeros(k, dtype=int),
                       np.full(k, budget), np.broadcast_to(kind, (k,)).astype(int))


@dataclass
class _Asks:
    """What each track's item asks, gathered once per change of the set of tracks (B tracks): row0 (B,) the
    item's first obstacle row, clearance (B,) m, goal (B, 3) m; plain (B,): goal, orientation and
    joint-limit rows only (made in the kernel), else general rows (via points) made here (`general`, the
    indices); polish (B,): plain without an orientation (the kernel's goal step moves the position only);
    ori_mode (B,), ori_target (B, 3, 3): the hand orientation's target as the kernel takes it, and
    ori_tolerance (B,) rad; pushed (B,): the cost acts (not on sampled tracks, which its rows alone take
    out); judged (B,): joint limits on."""

    items: np.ndarray
    item_of: list[int]
    kind_of: list[int]
    row0: np.ndarray
    clearance: np.ndarray
    goal: np.ndarray
    plain: np.ndarray
    pushed: np.ndarray
    judged: np.ndarray
    limit_rows: np.ndarray
    general: np.ndarray
    any_judged: bool
    unjudged: np.ndarray
    plain_rows: tuple          # the zero rows (R = 3, 6 with orientations) of a batch without general tracks
    polish: np.ndarray
    ori_mode: np.ndarray
    ori_target: np.ndarray
    ori_tolerance: np.ndarray
    turning: bool              # some track has an orientation target


@dataclass
class _Evaluation:
    """One iteration of every track: the next trajectories (B, T, D), each track's smallest excess (B,) m, its
    closest obstacle (B,), the bounding-sphere bound (B,) m, whether its final posture collides (B,), its goal
    error (B,) m, whether its constraints are met (B,), and the via point errors of the general tracks."""

    nxt: np.ndarray
    min_e: np.ndarray
    worst: np.ndarray
    bound_e: np.ndarray
    end_hit: np.ndarray
    goal_err: np.ndarray
    ok: np.ndarray
    via_err: dict[int, list[float]]


class _Search:
    """One call of avoid: the state of every item's tracks and the stages they go through (see avoid).

    Per item: `stage` 0 its own track alone, 1 bent motions joined, 2 restarts joined, 3 sampled, 4
    escalated; `results` its clear result once found; `best` its best valid trajectory so far (for a
    refusal); `held` a clear result of another track waiting while its own track is closing in."""

    def __init__(self, robot: Robot, arm: ArmSpheres, xi: np.ndarray, goal: np.ndarray, constraints: list,
                 obstacles: list, clearance: np.ndarray, vias: list, goal_tolerance_m: float, joint_limit_margin_rad: float,
                 max_iterations: int, restarts: int, batch: BatchObstacles, batch_items: np.ndarray):
        b, t_count, _ = xi.shape
        self.robot, self.arm, self.xi, self.goal = robot, arm, xi, goal
        self.constraints, self.obstacles, self.clearance, self.vias = constraints, obstacles, clearance, vias
        self.goal_tolerance_m, self.joint_limit_margin_rad = goal_tolerance_m, joint_limit_margin_rad
        self.max_iterations, self.restarts = max_iterations, restarts
        self.batch, self.batch_items = batch, batch_items
        self.basis = _row_basis(t_count, SUBSAMPLES)
        self.ramp = unit_ramp(t_count)
        self.w_cfg = interpolation(t_count, SUBSAMPLES)
        self.lo, self.hi = robot.lower + joint_limit_margin_rad, robot.upper - joint_limit_margin_rad
        self.targets = [hand_orientation(constraints[i], robot.fk_pose(xi[i, -1])[:3, :3]) for i in range(b)]
        self.general = np.array([bool(vias[i]) for i in range(b)])
        kernel_targets = [(0, np.eye(3)) if o is None else o.kernel_target() for o in self.targets]
        self.ori_mode = np.array([m for m, _ in kernel_targets], dtype=np.int64)
        self.ori_target = np.ascontiguousarray(np.stack([t for _, t in kernel_targets]), dtype=np.float64)
        self.ori_tolerance = np.array([np.inf if o is None else o.tolerance_rad for o in self.targets])
        self.limited = np.array([bool(constraints[i].joint_limits) for i in range(b)])
        self.results: list[AvoidanceResult | None] = [None] * b
        self.best: list[tuple[float, np.ndarray, int, float] | None] = [None] * b
        self.stage = np.zeros(b, dtype=int)
        self.escalations: list[Escalation | None] = [None] * b
        self.pending: dict[int, np.ndarray] = {}   # item -> the bent tracks that join with the restarts (P, T, D)
        self.held: dict[int, tuple[AvoidanceResult, int]] = {}   # item -> a clear result, the iteration it came
        self.own: dict[int, float] = {}            # item -> its own track's smallest excess in this evaluation
        self.total = np.zeros(b, dtype=int)
        self.first_budget = max_iterations if restarts == 0 else min(max_iterations, GOAL_POSTURE_AFTER)
        self.tracks = _Tracks(xi.copy(), np.arange(b), np.zeros(b, dtype=int), np.full(b, self.first_budget),
                              np.zeros(b, dtype=int))
        self.step = 0                              # the iterations so far (every item's own track has as many)

    def run(self) -> list[AvoidanceResult]:
        changed = True
        while len(self.tracks.item):
            if changed:
                asks = self._gather()
            ev = self._iterate(asks)
            self._record(asks, ev)
            alive = [self.results[i] is None for i in asks.item_of]
            joining = self._bend_ahead(asks, ev, alive) + self._next_stages(asks, ev, alive)
            all_alive = all(alive)
            if self.restarts > 0 and SAMPLED_EXTENSIONS > 0 and not all_alive:
                joining += self._last_resorts(asks, alive, joining)
            if not joining and not any(alive):
                break                           # every item has its result or has run out
            self.tracks.xi = ev.nxt
            self.tracks.iterations += 1
            self.step += 1
            changed = bool(joining) or not all_alive
            if changed:
                self._regroup(alive, all_alive, joining)
        return self._finish()

    # --- one iteration -------------------------------------------------------------------------------
    def _gather(self) -> _Asks:
        tr = self.tracks
        nb, dof = len(tr.item), self.xi.shape[2]
        plain = ~self.general[tr.item]
        judged = self.limited[tr.item]
        ori_mode = self.ori_mode[tr.item]
        turning = bool(ori_mode.any())
        r = 6 if turning else 3
        zero_rows = (np.zeros((nb, r), dtype=np.int64), np.zeros((nb, r, dof)), np.zeros((nb, r)),
                     np.zeros(nb, dtype=np.int64))
        return _Asks(np.unique(tr.item), tr.item.tolist(), tr.kind.tolist(),
                     self.batch_items[tr.item] * self.batch.per_item, self.clearance[tr.item], self.goal[tr.item],
                     plain, tr.kind != 3, judged, judged & plain, np.flatnonzero(~plain), bool(judged.any()), ~judged,
                     zero_rows, plain & (ori_mode == 0), ori_mode, self.ori_target[tr.item],
                     self.ori_tolerance[tr.item], turning)

    def _general_rows(self, asks: _Asks) -> tuple[dict[int, Rows], tuple]:
        """The rows of the general tracks (via points, and their orientation: constraints.constraint_rows)
        padded into (row_t (B, R), row_w (B, R, D), row_r (B, R), row_count (B,)); the other tracks get goal,
        orientation and joint-limit rows in the kernel (R = 3 of zeros here, 6 with orientations)."""
        tr, dof = self.tracks, self.xi.shape[2]
        rows_of: dict[int, Rows] = {}
        if not len(asks.general):
            return rows_of, asks.plain_rows
        for j in asks.general:
            i = tr.item[j]
            rows_of[j] = constraint_rows(self.robot, tr.xi[j], self.goal[i], self.constraints[i], self.targets[i],
                                         self.vias[i], self.goal_tolerance_m, self.joint_limit_margin_rad, np.eye(dof))
        nb = len(tr.item)
        r_max = max([6 if asks.turning else 3] + [len(r.t) for r in rows_of.values()])
        row_t = np.zeros((nb, r_max), dtype=np.int64)
        row_w = np.zeros((nb, r_max, dof))
        row_r = np.zeros((nb, r_max))
        row_count = np.zeros(nb, dtype=np.int64)
        for j, r in rows_of.items():
            k = len(r.t)
            row_t[j, :k], row_w[j, :k], row_r[j, :k], row_count[j] = r.t, r.w, r.resid, k
        return rows_of, (row_t, row_w, row_r, row_count)

    def _iterate(self, asks: _Asks) -> _Evaluation:
        """The evaluation of every track and its next value, in one kernel; then the constraints judged."""
        tr, robot, arm = self.tracks, self.robot, self.arm
        rows_of, rows = self._general_rows(asks)
        chain = robot.chain
        members, g_start, g_frame, g_local, g_radius = arm.groups
        ebasis, egram, ekw, kwt = self.basis
        nxt, min_e, worst, bound_e, end_hit, goal_err, angle = parallel_kernels.iterate(
            tr.xi, self.w_cfg, asks.row0, asks.clearance, asks.goal, asks.pushed, asks.limit_rows, asks.polish, *rows,
            asks.ori_mode, asks.ori_target, chain._base, chain._sin_part, chain._cos_part, chain.axes, chain.tail, arm.joint, arm.centers, arm.radii,
            members, g_start, g_frame, g_local, g_radius, self.batch.packed.table, self.batch.packed.bound,
            self.batch.per_item, BUFFER_M, ARC_FACTOR / 2, CHOMP_STEP, CHOMP_MAX_STEP_RAD, self.lo, self.hi, TARGET_M,
            PSEUDO_INVERSE_DAMPING, COLLISION_DAMPING, ebasis, egram, ekw, kwt, self.ramp, MAX_STEP_RAD)
        ok = goal_err < self.goal_tolerance_m
        if asks.turning:
            ok &= angle < asks.ori_tolerance
        if asks.any_judged:
            # within the joint limits as constraints.constraint_rows judges it
            ok &= kernels.within_limits(tr.xi, robot.lower, robot.upper) | asks.unjudged
        via_err: dict[int, list[float]] = {}
        for j, r in rows_of.items():
            via_err[j], ok[j], goal_err[j] = r.via_errors, r.ok, r.goal_error_m
        return _Evaluation(nxt, min_e, worst, bound_e, end_hit, goal_err, ok, via_err)

    def _record(self, asks: _Asks, ev: _Evaluation) -> None:
        """Results and best trajectories of this evaluation (tracks are in order: an item's first track before
        its others), on Python lists: a handful of tracks (an item's tracks leave once it has its result)."""
        tr = self.tracks
        self.total[asks.items] += 1
        ok_of, min_of = ev.ok.tolist(), ev.min_e.tolist()
        own_prev, self.own = self.own, {}
        for j in range(len(tr.item)):
            i = asks.item_of[j]
            if asks.kind_of[j] == 0:
                self.own[i] = min_of[j]
            if not ok_of[j]:
                continue
            if self.best[i] is None or min_of[j] > self.best[i][0]:
                self.best[i] = (min_of[j], tr.xi[j].copy(), int(ev.worst[j]), float(ev.goal_err[j]))
            if min_of[j] >= 0 and self.results[i] is None and (i not in self.held or asks.kind_of[j] == 0):
                fine = fine_excess(self.robot, self.arm, self.batch, int(self.batch_items[i]), float(self.clearance[i]),
                                   tr.xi[j])
                if fine is not None and fine < 0:
                    continue          # a large step whose sweep the waypoints' margins do not cover: not clear
                low = min_of[j] if fine is None else min(min_of[j], fine)
                res = AvoidanceResult(tr.xi[j].copy(), True, int(self.total[i]) - 1,
                                      clearance_value(low, float(ev.bound_e[j]), self.clearance[i]),
                                      int(ev.worst[j]), float(ev.goal_err[j]), ev.via_err.get(j, []),
                                      start=TRACK_KINDS[asks.kind_of[j]], escalation=self.escalations[i])
                if (HOLD_ITERATIONS and asks.kind_of[j] != 0
                        and _closing_in(self.own.get(i, -np.inf), own_prev.get(i, -np.inf))):
                    self.held[i] = (res, int(self.total[i]))   # the own track, closing in, gets HOLD_ITERATIONS more
                else:
                    self.results[i] = res
        for i in [i for i, (_, at) in self.held.items() if self.total[i] - at >= HOLD_ITERATIONS]:
            res, _ = self.held.pop(i)
            if self.results[i] is None:
                self.results[i] = res

    # --- the stages: which tracks join ----------------------------------------------------------------
    def _bend(self, i: int, xi_i: np.ndarray) -> list[_Tracks]:
        """Item i's trajectory xi_i (T, D) bent onto other final postures: the first ones as new tracks, the
        next ones pending for the restarts."""
        first, late = bent_motions(self.robot, self.arm, self.batch, self.batch_items[i], self.clearance[i], xi_i,
                                   self.goal[i], self.targets[i], self.lo, self.hi)
        if len(late):
            self.pending[i] = late
        return [_Tracks.new(first, i, RESTART_BUDGET, 1)] if len(first) else []

    def _bend_ahead(self, asks: _Asks, ev: _Evaluation, alive: list[bool]) -> list[_Tracks]:
        """After the own track's last lone iteration: for the items whose final posture collides in it, the
        bent motions made from its next trajectory (this iteration's update), joining the next iteration
        beside it (if that one is clear, it is the result: an item's own track comes first)."""
        if not (self.step == self.first_budget - 1 and self.restarts > 0 and BEND_AHEAD):
            return []
        tr, joining = self.tracks, []
        for j in np.flatnonzero((tr.kind == 0) & ev.end_hit).tolist():
            i = asks.item_of[j]
            if alive[j] and self.stage[i] == 0:
                self.stage[i] = 1
                tr.budget[j] = min(self.max_iterations, RESTART_AFTER)
                joining += self._bend(i, ev.nxt[j])
        return joining

    def _next_stages(self, asks: _Asks, ev: _Evaluation, alive: list[bool]) -> list[_Tracks]:
        """Tracks that ran out of iterations: another track's end; an own track's end of a stage, which
        brings the next one's tracks (bent motions, then the restarts with the pending bent motions)."""
        tr, joining = self.tracks, []
        for j in np.flatnonzero(tr.iterations >= tr.budget).tolist():
            if not alive[j]:
                continue
            i = asks.item_of[j]
            if tr.kind[j] != 0 or self.restarts == 0 or self.stage[i] == 2:
                alive[j] = False
                continue
            if self.stage[i] == 0:
                self.stage[i] = 1
                tr.budget[j] = min(self.max_iterations, RESTART_AFTER)
                if ev.end_hit[j]:
                    joining += self._bend(i, tr.xi[j])
            if tr.iterations[j] >= tr.budget[j]:
                self.stage[i] = 2
                tr.budget[j] = self.max_iterations
                joining.append(_Tracks.new(restart_seeds(tr.xi[j], self.restarts, seed=RESTART_SEED), i,
                                           RESTART_BUDGET, 2))
                if i in self.pending:
                    joining.append(_Tracks.new(self.pending.pop(i), i, RESTART_BUDGET, 1))
        return joining

    def _last_resorts(self, asks: _Asks, alive: list[bool], joining: list[_Tracks]) -> list[_Tracks]:
        """Items whose every track ran out: a held clear result stands; else one more track from a sampled
        path (stage 3), and when that is missing or ran out too, the escalation's (stage 4), once."""
        going = {i for a, i in zip(alive, asks.item_of) if a} | {int(p.item[0]) for p in joining}
        more: list[_Tracks] = []
        for i in sorted(set(asks.item_of) - going):
            if i in self.held:
                self.results[i] = self.held.pop(i)[0]     # no track of the item goes on: the clear one held stands
            if self.results[i] is not None:
                continue
            args = (self.robot, self.arm, self.obstacles[i], self.clearance[i], self.xi[i], self.goal[i],
                    self.targets[i], self.lo, self.hi)
            path = None
            if self.stage[i] == 2:
                self.stage[i] = 3
                path = sampled_start(*args)
                if path is not None:
                    more.append(_Tracks.new(path[None], i, RESTART_BUDGET, 3))
            if path is None and self.stage[i] == 3 and ESCALATION_IK_SEEDS > 0:
                self.stage[i] = 4                          # the plan would be refused: the escalation, once
                path, self.escalations[i] = escalated_start(*args)
                if path is not None:
                    more.append(_Tracks.new(path[None], i, ESCALATION_ITERATIONS, 3))
        return more

    def _regroup(self, alive: list[bool], all_alive: bool, joining: list[_Tracks]) -> None:
        """The tracks that go on, with the joining ones, each item's tracks together and in order."""
        tr = self.tracks
        parts = ([tr] if all_alive else [tr.take(np.array(alive, dtype=bool))]) + joining
        tr = _Tracks.join(parts) if len(parts) > 1 else parts[0]
        if joining and len(self.results) > 1:
            tr = tr.take(np.argsort(tr.item, kind="stable"))     # (one item's tracks are in order already)
        self.tracks = tr

    def _finish(self) -> list[AvoidanceResult]:
        for i, (res, _) in self.held.items():
            if self.results[i] is None:
                self.results[i] = res
        for i in range(len(self.results)):
            if self.results[i] is None:
                bm, bx, bw, ge = self.best[i] if self.best[i] is not None else (-np.inf, self.xi[i].copy(), -1, np.nan)
                self.results[i] = AvoidanceResult(bx, False, int(self.total[i]),
                                                  clearance_value(bm, np.inf, self.clearance[i]), bw, ge, [],
                                                  reason="no collision-free motion found",
                                                  escalation=self.escalations[i])
        return self.results  # type: ignore[return-value]


def avoid(robot: Robot, arm: ArmSpheres, xi: np.ndarray, goal: np.ndarray, constraints: list, obstacles: list,
          clearance: np.ndarray, vias: list, goal_tolerance_m: float, joint_limit_margin_rad: float,
          max_iterations: int = MAX_ITERATIONS, restarts: int = RESTARTS, batch: BatchObstacles | None = None,
          batch_items: np.ndarray | None = None) -> list[AvoidanceResult]:
    """Make each trajectory of xi (B, T, D) (already projected onto its constraints) collision-free
    against its obstacles (a list of Obstacle per item), keeping goal (B, 3), constraints (Constraints per
    item) and vias (per item: (t, kind, target, tol)) met. Never raises for an item.

    The stages of an item: its own trajectory (its first track) iterates alone GOAL_POSTURE_AFTER times;
    if it is not clear and its final posture collides, its motion bent onto other final postures joins
    (starts.bent_motions: the first of them at once, the others later); after RESTART_AFTER iterations,
    `restarts` tracks of smooth noise around the first track join too, with the other bent ones. When
    every track of an item has run out, a sampled track (starts.sampled_start) joins; when that is missing
    or has run out too, the escalation (starts.escalated_start) gives one more, once. Every track of every
    item is iterated together in one batch; an item's result is its first track to come out clear (the
    first track before the others of the same iteration), except that a clear track other than the first
    waits HOLD_ITERATIONS while the first is closing in (_closing_in).
    batch, batch_items (B,): the obstacles already packed (BatchObstacles.of) and each item's index in it,
    instead of packing `obstacles`."""
    b = xi.shape[0]
    xi = np.array(xi, dtype=np.float64)
    if batch is None:
        batch, batch_items = BatchObstacles.of(obstacles), np.arange(b)
    return _Search(robot, arm, xi, goal, constraints, obstacles, clearance, vias, goal_tolerance_m,
                   joint_limit_margin_rad, max_iterations, restarts, batch, batch_items).run()


def _closing_in(now: float, before: float) -> bool:
    """Whether a track whose smallest excess went from before to now (m) is closing in: it rose, and would
    be >= 0 after one more iteration at HOLD_RATE_FACTOR times that rise, or is within HOLD_WITHIN_M of 0."""
    return now > before and now + max(HOLD_RATE_FACTOR * (now - before), HOLD_WITHIN_M) >= 0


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
    start: str | None = None       # what the clear trajectory started from: one of TRACK_KINDS


def avoid_obstacles(robot: Robot, xi: np.ndarray, goal: np.ndarray, constraints: list, vias: list,
                    cfg: ProjectionConfig) -> list[ObstacleOutcome]:
    """The obstacle stage of a plan, for trajectories xi (B, T, D) that the projection made meet their
    other constraints (vias: each item's resolved via points, ProjectionResult.vias): refuses goals inside an obstacle (UnreachableGoalError) and starts in collision
    (InfeasibleConstraintsError naming the obstacle), makes the rest collision-free or refuses them
    with the penetration left and the obstacle's field."""
    b = xi.shape[0]
    out: list[ObstacleOutcome | None] = [None] * b
    try:
        arm = arm_spheres(robot)
    except ArmGeometryError as e:
        return [ObstacleOutcome(xi[i], None, 0, e) for i in range(b)]
    clearance = np.array([c.clearance_m for c in constraints], dtype=np.float64)
    batch = BatchObstacles.of([list(c.obstacles) for c in constraints])
    per = batch.per_item
    # every item's goal against each of its obstacles (padding rows are far), and its start configuration
    goal_sd, _ = kernels.signed_distances(batch.packed.table, np.repeat(goal, per, axis=0),
                                          np.arange(b * per, dtype=np.int64))
    start_e, start_worst, start_bound = excess(robot, arm, batch, np.arange(b), clearance, xi[:, :1],
                                               buffer_m=BUFFER_M)
    todo = []
    for i, cons in enumerate(constraints):
        obs = cons.obstacles
        inside = np.flatnonzero(goal_sd[i * per:i * per + len(obs)] < clearance[i])
        if len(inside):
            out[i] = ObstacleOutcome(xi[i], None, 0, UnreachableGoalError(
                f"the goal {np.round(goal[i], 4).tolist()} is within {clearance[i]:.3f} m of obstacle "
                f"{obs[int(inside[0])].label}: the hand cannot reach it", best_distance_m=None, field="goal"))
            continue
        start_clear = clearance_value(float(start_e[i]), float(start_bound[i]), clearance[i])
        if start_clear < clearance[i]:
            o = obs[int(start_worst[i])]
            out[i] = ObstacleOutcome(xi[i], start_clear, 0, InfeasibleConstraintsError(
                f"the start configuration is {start_clear:.3f} m from obstacle {o.label} (clearance "
                f"{clearance[i]:.3f} m): no motion from there is collision-free",
                best_distance_m=float(clearance[i] - start_clear), field=o.field))
            continue
        todo.append(i)
    if todo:
        res = avoid(robot, arm, xi[todo], goal[todo], [constraints[i] for i in todo],
                    [list(constraints[i].obstacles) for i in todo], clearance[todo], [vias[i] for i in todo],
                    cfg.goal_tolerance_m, cfg.joint_limit_margin_rad, batch=batch, batch_items=np.array(todo))
        for i, r in zip(todo, res):
            obs = constraints[i].obstacles
            err = None
            if not r.success:
                err = _refusal(r, list(obs), float(clearance[i]))
            out[i] = ObstacleOutcome(r.positions, r.min_clearance_m, r.iterations, err, r.goal_error_m, r.via_errors,
                                     r.start if r.success else None)
    return out  # type: ignore[return-value]


def _refusal(r: AvoidanceResult, obs: list, clearance: float) -> InfeasibleConstraintsError:
    """The typed refusal of an item avoid could not make clear: the penetration left and the closest
    obstacle; when the escalation found no clear posture at the goal at all, that, and the obstacles
    that block the most postures (field: the first of them)."""
    o = obs[r.worst] if r.worst >= 0 else None
    pen = max(0.0, clearance - r.min_clearance_m)
    esc = r.escalation
    if esc is not None and esc.solutions > 0 and esc.clear == 0:
        order = [int(k) for k in np.argsort(-esc.blocking, kind="stable") if esc.blocking[k] > 0][:3]
        top = obs[order[0]] if order else o
        named = "; ".join([f"obstacle {obs[order[0]].label} blocks {int(esc.blocking[order[0]])} of them (the closest "
                           f"obstacle of each)"] + [f"{obs[k].label} {int(esc.blocking[k])}" for k in order[1:]]
                          if order else [])
        return InfeasibleConstraintsError(
            f"no collision-free posture of the arm with the hand at the goal among {esc.solutions} IK solutions "
            f"(seeds uniform over the joint range): every one is within the clearance ({clearance:.3f} m) of an "
            f"obstacle; {named}. The obstacles appear to block the goal itself (the best motion found stays "
            f"{pen * 1000:.1f} mm inside the clearance)", best_distance_m=pen,
            field=top.field if top else "constraints.obstacles")
    found = ""
    if esc is not None and esc.solutions == 0:
        found = f"; none of {ESCALATION_IK_SEEDS} IK seeds uniform over the joint range reached the goal"
    elif esc is not None:
        found = (f"; {esc.clear} collision-free postures at the goal among {esc.solutions} IK solutions, no "
                 f"path to them within {ESCALATION_EXTENSIONS} extensions" if not esc.found else
                 "; a sampled path to a clear goal posture did not pass the certification")
    return InfeasibleConstraintsError(
        f"no collision-free motion found in {r.iterations} iterations: the arm stays {pen * 1000:.1f} mm inside "
        f"the clearance ({clearance:.3f} m) of obstacle {o.label if o else '?'}{found}", best_distance_m=pen,
        field=o.field if o else "constraints.obstacles")

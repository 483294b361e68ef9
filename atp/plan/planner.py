"""Planning: (goal, c, z, constraints) -> decode with the VAE -> project -> time-parametrize.

Batched: the service hands over all the requests that arrived together; they decode in one forward
pass and project in one call. Pure apart from the clock used for timings.
Shapes: goals (B, 3) m; codes (B,) int; z (B, Z).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import torch

from atp.plan import avoidance
from atp.errors import AtpError, InfeasibleConstraintsError, InvalidArgumentError, UnreachableGoalError
from atp.plan.projection import Constraints, ProjectionConfig, apply_start, project
from atp.learn.region import GoalRegion
from atp.store import LoadedModel
from atp.plan.timing import parametrize


@dataclass(frozen=True)
class PlanRequest:
    goal: tuple[float, float, float]
    c: int
    z: tuple[float, ...] | None = None
    constraints: Constraints = field(default_factory=Constraints)
    project: bool = True
    duration_s: float | None = None
    goal_tolerance_m: float | None = None


@dataclass
class PlanResult:
    positions: np.ndarray            # (T, D) rad
    velocities: np.ndarray           # (T, D) rad/s
    time_from_start: np.ndarray      # (T,) s
    goal_error_m: float
    raw_goal_error_m: float
    via_errors: list[float]
    c: int
    z: list[float]
    iterations: int
    converged: bool
    duration_s: float
    stretched: bool
    timing_ms: dict
    min_clearance_m: float | None = None     # with obstacles: the certified smallest distance to any (m)
    avoidance: str | None = None             # with obstacles: what the clear motion started from (TRACK_KINDS)


def check_unprojected(robot, positions: np.ndarray, constraints: Constraints) -> float:
    """A decoded trajectory (T, D) that is not projected is returned only if it keeps its clearance from
    every obstacle -> its certified smallest distance (m); raises InfeasibleConstraintsError otherwise."""
    from atp.robot.spheres import arm_spheres
    from atp.plan.avoidance import certified_clearance

    obs = list(constraints.obstacles)
    dist, worst = certified_clearance(robot, arm_spheres(robot), positions[None], [obs],
                                      np.array([constraints.clearance_m]))
    if dist[0] < constraints.clearance_m:
        o = obs[int(worst[0])]
        raise InfeasibleConstraintsError(
            f"the decoded motion (project=false) comes {dist[0]:.3f} m from obstacle {o.label}, inside the "
            f"clearance {constraints.clearance_m:.3f} m; plan with project=true to avoid it",
            best_distance_m=float(constraints.clearance_m - dist[0]), field=o.field)
    return float(dist[0])


def check_goal_in_region(goal: np.ndarray, region: GoalRegion, model: str) -> None:
    """Goals outside the model's goal region are refused before planning: the model generalises around
    its training goals, not across the room."""
    dist = region.distance_m(goal)
    if dist > region.margin_m:
        what = "from the nearest training goal" if region.points_m is not None else "outside the workspace box"
        raise UnreachableGoalError(
            f"goal {np.round(goal, 4).tolist()} is {dist:.3f} m {what} of model {model}, which plans "
            f"{region.describe()}", best_distance_m=None, field="goal")


class NumpyDecoder:
    """The decoder's forward pass in float64 numpy, from the model's own weights: at the batch sizes
    of a service (1-64) torch's per-call overhead is most of a decode. Tested against the model."""

    def __init__(self, model):
        layers = [m for m in model.decoder if isinstance(m, torch.nn.Linear)]
        self.weights = [(m.weight.detach().double().numpy().T.copy(), m.bias.detach().double().numpy().copy())
                        for m in layers]
        n = model.normalizer
        self.goal_mean, self.goal_std = n.goal_mean.double().numpy(), n.goal_std.double().numpy()
        self.center, self.half = n.joint_center.double().numpy(), n.joint_half_range.double().numpy()
        self.k = model.config.latent_discrete
        self.shape = (model.config.num_waypoints, model.config.dof)

    def __call__(self, goals: np.ndarray, codes: np.ndarray, z: np.ndarray) -> np.ndarray:
        """goals (B, 3) m, codes (B,) int, z (B, Z) -> xi (B, T, D) rad."""
        h = np.concatenate([z, np.eye(self.k)[codes], (goals - self.goal_mean) / self.goal_std], axis=1)
        for i, (w, b) in enumerate(self.weights):
            h = h @ w + b
            if i < len(self.weights) - 1:
                np.maximum(h, 0.0, out=h)
        return h.reshape(-1, *self.shape) * self.half + self.center


class Planner:
    """Plans with one loaded model."""

    def __init__(self, loaded: LoadedModel):
        self.loaded = loaded
        self.model = loaded.model
        self.robot = loaded.robot
        self.k = self.model.config.latent_discrete
        self.z_dim = self.model.config.latent_continuous
        self.decoder = NumpyDecoder(self.model)
        self.home = np.asarray(loaded.manifest.get("home", self.robot.home), dtype=np.float64)
        self.region = GoalRegion.from_manifest(loaded.manifest)
        avoidance.warm_up(self.robot)

    def validate(self, req: PlanRequest) -> None:
        goal = np.asarray(req.goal, dtype=np.float64)
        if goal.shape != (3,) or not np.all(np.isfinite(goal)):
            raise InvalidArgumentError("goal must be 3 finite numbers (m)", field="goal")
        if not (isinstance(req.c, (int, np.integer)) and 0 <= req.c < self.k):
            raise InvalidArgumentError(f"c must be an integer in 0..{self.k - 1}, got {req.c!r}", field="c")
        if req.z is not None:
            z = np.asarray(req.z, dtype=np.float64)
            if z.shape != (self.z_dim,) or not np.all(np.isfinite(z)):
                raise InvalidArgumentError(f"z must be {self.z_dim} finite numbers", field="z")
        start = req.constraints.start
        if start is not None:
            s = np.asarray(start, dtype=np.float64)
            if s.shape != (self.robot.dof,) or not np.all(np.isfinite(s)):
                raise InvalidArgumentError(f"start must be {self.robot.dof} finite joint values (rad)",
                                           field="constraints.start")
            if not self.robot.within_limits(s):
                raise InvalidArgumentError("start is outside the joint limits", field="constraints.start")
        check_goal_in_region(goal, self.region, self.loaded.ident)

    def plan_batch(self, requests: list[PlanRequest]) -> list[PlanResult | AtpError]:
        """Plan every request; an item that fails is returned as its error, the others are unaffected."""
        out: list[PlanResult | AtpError | None] = [None] * len(requests)
        ok = []
        for i, r in enumerate(requests):
            try:
                self.validate(r)
                ok.append(i)
            except AtpError as e:
                out[i] = e
        if not ok:
            return out  # type: ignore[return-value]
        t0 = time.perf_counter()
        goals = np.array([requests[i].goal for i in ok], dtype=np.float64)
        codes = np.array([int(requests[i].c) for i in ok])
        z = np.array([requests[i].z if requests[i].z is not None else [0.0] * self.z_dim for i in ok],
                     dtype=np.float64)
        xi = self.decoder(goals, codes, z)
        # Every demonstration starts at the model's home posture (their common start, in the manifest);
        # the decoder reproduces it only to ~0.05 rad. A projected plan without a start of its own starts
        # exactly there, the difference spread smoothly like any start constraint.
        to_home = [j for j, i in enumerate(ok) if requests[i].project and requests[i].constraints.start is None]
        if to_home:
            xi[to_home] = apply_start(xi[to_home], np.broadcast_to(self.home, (len(to_home), self.robot.dof)))
        t1 = time.perf_counter()
        proj_idx = [j for j, i in enumerate(ok) if requests[i].project]
        unprojected = [j for j, i in enumerate(ok) if not requests[i].project]
        raw_err = np.full(len(ok), np.nan)
        unprojected_clearance: dict[int, float] = {}
        if unprojected:
            raw_err[unprojected] = np.linalg.norm(self.robot.fk(xi[unprojected, -1]) - goals[unprojected], axis=1)
            for j in unprojected:
                if requests[ok[j]].constraints.obstacles:
                    try:
                        unprojected_clearance[j] = check_unprojected(self.robot, xi[j], requests[ok[j]].constraints)
                    except AtpError as e:
                        unprojected_clearance[j] = e     # type: ignore[assignment]
        projected = {}
        if proj_idx:
            # Requests with their own goal tolerance are grouped by tolerance.
            by_tol: dict[float | None, list[int]] = {}
            for j in proj_idx:
                by_tol.setdefault(requests[ok[j]].goal_tolerance_m, []).append(j)
            for tol, js in by_tol.items():
                cfg = ProjectionConfig() if tol is None else ProjectionConfig(goal_tolerance_m=tol)
                res = project(self.robot, xi[js], goals[js], [requests[ok[j]].constraints for j in js], cfg)
                projected.update(zip(js, res))
                raw_err[js] = [r.raw_goal_error_m for r in res]
        t2 = time.perf_counter()
        for j, i in enumerate(ok):
            req = requests[i]
            if j in projected:
                pr = projected[j]
                if pr.error is not None:
                    out[i] = pr.error
                    continue
                positions, goal_err, iters, conv, via = pr.positions, pr.goal_error_m, pr.iterations, pr.converged, pr.via_errors
            else:
                if isinstance(unprojected_clearance.get(j), AtpError):
                    out[i] = unprojected_clearance[j]
                    continue
                positions, goal_err, iters, conv, via = xi[j], float(raw_err[j]), 0, False, []
            try:
                # with the joint limits on, the executed curve keeps within them between waypoints too
                limits = (self.robot.lower, self.robot.upper) if req.constraints.joint_limits else (None, None)
                timing = parametrize(positions, self.robot.velocity_limits, req.duration_s, *limits)
            except AtpError as e:
                out[i] = e
                continue
            out[i] = PlanResult(
                positions=positions, velocities=timing.velocities, time_from_start=timing.time_from_start,
                goal_error_m=float(goal_err), raw_goal_error_m=float(raw_err[j]), via_errors=via,
                c=int(req.c), z=z[j].tolist(), iterations=iters, converged=conv, duration_s=timing.duration_s,
                stretched=timing.stretched,
                timing_ms={"decode": (t1 - t0) * 1000 / len(ok), "project": (t2 - t1) * 1000 / len(ok)},
                min_clearance_m=projected[j].min_clearance_m if j in projected else unprojected_clearance.get(j),
                avoidance=projected[j].avoidance_start if j in projected else None)
        return out  # type: ignore[return-value]

    def encode(self, positions: np.ndarray) -> dict:
        """positions (T, D) rad -> c, c_probs, z, predicted goal."""
        t = self.model.config.num_waypoints
        positions = np.asarray(positions, dtype=np.float64)
        if positions.shape != (t, self.robot.dof) or not np.all(np.isfinite(positions)):
            raise InvalidArgumentError(f"trajectory must be {t} waypoints of {self.robot.dof} finite joint values",
                                       field="positions")
        probs, z, goal = self.model.encode(torch.as_tensor(positions[None], dtype=torch.float32))
        return {"c": int(probs[0].argmax()), "c_probs": probs[0].tolist(), "z": z[0].tolist(),
                "predicted_goal": goal[0].tolist()}

"""Planning: a batch of requests walks the stages once, in order, the planner calling each:

    validate -> decode (atp/plan/decode.py) -> start at home -> project (atp/plan/projection.py)
             -> avoid obstacles (atp/plan/avoidance.py, with its bent motions and sampled starts)
             -> time-parametrize (atp/plan/timing.py)

Batched: the service hands over all the requests that arrived together; they decode in one forward
pass and project in one call. An item that fails at a stage carries its typed error from there on; the
others are unaffected. Pure apart from the clock used for timings.
Shapes: goals (B, 3) m; codes (B,) int; z (B, Z); xi (B, T, D) rad.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import torch

from atp.errors import AtpError, InfeasibleConstraintsError, InvalidArgumentError, UnreachableGoalError
from atp.learn.region import GoalRegion
from atp.plan import avoidance
from atp.plan.clearance import certified_clearance
from atp.plan.constraints import (Constraints, ProjectionConfig, apply_start, apply_start_velocity, from_phase,
                                  hand_orientation)
from atp.plan.decode import NumpyDecoder
from atp.plan.projection import project
from atp.plan.timing import DEFAULT_DURATION_S, parametrize
from atp.robot.orientation import HandOrientation
from atp.robot.spheres import arm_spheres
from atp.store import LoadedModel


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
    goal_orientation_error_rad: float | None = None       # with an orientation target: the angle to it at the
    raw_goal_orientation_error_rad: float | None = None   # end, and the decoder's (rad)
    orientation: HandOrientation | None = None            # that target (hold_orientation: the decoder's own)


@dataclass
class _Stage:
    """One item on its way through the stages: its trajectory (T, D) rad so far, goal errors (m) after
    the projection and of the decoder, the projection's iterations, via point errors, the avoidance's
    certified clearance (m) and what the clear motion started from, or the error that stopped it."""

    positions: np.ndarray
    goal_error_m: float
    raw_goal_error_m: float
    iterations: int = 0
    converged: bool = False
    via_errors: list[float] = field(default_factory=list)
    min_clearance_m: float | None = None
    avoidance: str | None = None
    error: AtpError | None = None
    orientation: HandOrientation | None = None
    raw_orientation_error_rad: float | None = None

    def avoided(self, outcome: avoidance.ObstacleOutcome) -> None:
        """Take the obstacle stage's outcome (its trajectory, and its goal and via errors when it is clear)."""
        self.positions, self.min_clearance_m, self.error = outcome.positions, outcome.min_clearance_m, outcome.error
        self.avoidance = outcome.start
        if outcome.error is None:
            self.goal_error_m, self.via_errors = outcome.goal_error_m, outcome.via_errors


def check_unprojected(robot, positions: np.ndarray, constraints: Constraints) -> float:
    """A decoded trajectory (T, D) that is not projected is returned only if it keeps its clearance from
    every obstacle -> its certified smallest distance (m); raises InfeasibleConstraintsError otherwise."""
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
        if req.constraints.start_velocity is not None:
            v = np.asarray(req.constraints.start_velocity, dtype=np.float64)
            if v.shape != (self.robot.dof,) or not np.all(np.isfinite(v)):
                raise InvalidArgumentError(f"start_velocity must be {self.robot.dof} finite joint velocities (rad/s)",
                                           field="constraints.start_velocity")
            over = np.flatnonzero(np.abs(v) > self.robot.velocity_limits)
            if len(over):
                j = int(over[0])
                raise InvalidArgumentError(
                    f"start_velocity of {self.robot.joint_names[j]} is {v[j]:.3f} rad/s, past its limit "
                    f"{self.robot.velocity_limits[j]:.3f} rad/s", field="constraints.start_velocity")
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
        batch = [requests[i] for i in ok]
        t0 = time.perf_counter()
        goals, codes, z = self._latents(batch)
        xi = self._start_at_home(self.decoder(goals, codes, z), batch)
        t1 = time.perf_counter()
        stages = self._unprojected(xi, goals, batch)
        stages.update(self._project_and_avoid(xi, goals, batch))
        t2 = time.perf_counter()
        timing_ms = {"decode": (t1 - t0) * 1000 / len(ok), "project": (t2 - t1) * 1000 / len(ok)}
        for j, i in enumerate(ok):
            out[i] = self._timed(batch[j], stages[j], z[j], timing_ms)
        return out  # type: ignore[return-value]

    # --- the stages, in order ---------------------------------------------------------------------------
    def _latents(self, batch: list[PlanRequest]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The decoder's inputs: goals (B, 3) m, codes (B,), z (B, Z) (zeros where a request gives none)."""
        goals = np.array([r.goal for r in batch], dtype=np.float64)
        codes = np.array([int(r.c) for r in batch])
        z = np.array([r.z if r.z is not None else [0.0] * self.z_dim for r in batch], dtype=np.float64)
        return goals, codes, z

    def _start_at_home(self, xi: np.ndarray, batch: list[PlanRequest]) -> np.ndarray:
        """Every demonstration starts at the model's home posture (their common start, in the manifest);
        the decoder reproduces it only to ~0.05 rad. A projected plan without a start of its own starts
        exactly there, the difference spread smoothly like any start constraint. xi (B, T, D)."""
        to_home = [j for j, r in enumerate(batch) if r.project and r.constraints.start is None]
        if to_home:
            xi[to_home] = apply_start(xi[to_home], np.broadcast_to(self.home, (len(to_home), self.robot.dof)))
        phased = [j for j, r in enumerate(batch) if r.constraints.start_phase]
        if phased:
            # going on with the taught motion from a phase of it: its part from there on, the start moved below
            xi[phased] = from_phase(xi[phased], np.array([batch[j].constraints.start_phase for j in phased]))
        for j, r in enumerate(batch):
            if r.constraints.start_velocity is not None:
                # from a moving state: the start is the request's (projection), the start leaves at its velocity
                start = np.asarray(r.constraints.start, dtype=np.float64)
                moved = apply_start(xi[j:j + 1], start[None])
                segment = (r.duration_s or DEFAULT_DURATION_S) / (xi.shape[1] - 1)
                v = np.asarray(r.constraints.start_velocity)[None]
                if r.constraints.start_phase:
                    v = v - (moved[:, 1] - moved[:, 0]) / segment   # mid-motion it moves already: bend the rest
                xi[j] = apply_start_velocity(moved, v, segment)[0]
        return xi

    def _unprojected(self, xi: np.ndarray, goals: np.ndarray, batch: list[PlanRequest]) -> dict[int, "_Stage"]:
        """Items with project=false: the decoded motion as it is, checked against its obstacles."""
        js = [j for j, r in enumerate(batch) if not r.project]
        out: dict[int, _Stage] = {}
        if not js:
            return out
        raw = np.linalg.norm(self.robot.fk(xi[js, -1]) - goals[js], axis=1)
        for j, err in zip(js, raw):
            stage = _Stage(xi[j], float(err), float(err))
            cons = batch[j].constraints
            if cons.orientation_field is not None:
                rot = self.robot.fk_pose(xi[j, -1])[:3, :3]
                stage.orientation = hand_orientation(cons, rot)
                stage.raw_orientation_error_rad = stage.orientation.error_rad(rot)
            if batch[j].constraints.obstacles:
                try:
                    stage.min_clearance_m = check_unprojected(self.robot, xi[j], batch[j].constraints)
                except AtpError as e:
                    stage.error = e
            out[j] = stage
        return out

    def _project_and_avoid(self, xi: np.ndarray, goals: np.ndarray, batch: list[PlanRequest]) -> dict[int, "_Stage"]:
        """Items with project=true, grouped by their goal tolerance: projected onto their constraints, then
        the ones with obstacles that the projection met made collision-free."""
        by_tol: dict[float | None, list[int]] = {}
        for j, r in enumerate(batch):
            if r.project:
                by_tol.setdefault(r.goal_tolerance_m, []).append(j)
        out: dict[int, _Stage] = {}
        for tol, js in by_tol.items():
            cfg = ProjectionConfig() if tol is None else ProjectionConfig(goal_tolerance_m=tol)
            projected = project(self.robot, xi[js], goals[js], [batch[j].constraints for j in js], cfg)
            for j, pr in zip(js, projected):
                out[j] = _Stage(pr.positions, pr.goal_error_m, pr.raw_goal_error_m, pr.iterations, pr.converged,
                                pr.via_errors, error=pr.error, orientation=pr.orientation,
                                raw_orientation_error_rad=pr.raw_orientation_error_rad)
            avoiding = [(j, pr) for j, pr in zip(js, projected) if batch[j].constraints.obstacles and pr.converged]
            if avoiding:
                ks = [j for j, _ in avoiding]
                outcomes = avoidance.avoid_obstacles(self.robot, np.stack([pr.positions for _, pr in avoiding]),
                                                     goals[ks], [batch[j].constraints for j in ks],
                                                     [pr.vias for _, pr in avoiding], cfg)
                for j, o in zip(ks, outcomes):
                    out[j].avoided(o)
        return out

    def _timed(self, req: PlanRequest, stage: "_Stage", z: np.ndarray, timing_ms: dict) -> PlanResult | AtpError:
        """The time parametrization of an item that came through the other stages, as its result."""
        if stage.error is not None:
            return stage.error
        try:
            # with the joint limits on, the executed curve keeps within them between waypoints too
            limits = (self.robot.lower, self.robot.upper) if req.constraints.joint_limits else (None, None)
            timing = parametrize(stage.positions, self.robot.velocity_limits, req.duration_s, *limits,
                                 start_velocity=req.constraints.start_velocity)
        except AtpError as e:
            return e
        angle = None
        if stage.orientation is not None:
            angle = stage.orientation.error_rad(self.robot.fk_pose(stage.positions[-1])[:3, :3])
        return PlanResult(
            positions=stage.positions, velocities=timing.velocities, time_from_start=timing.time_from_start,
            goal_error_m=float(stage.goal_error_m), raw_goal_error_m=float(stage.raw_goal_error_m),
            via_errors=stage.via_errors, c=int(req.c), z=z.tolist(), iterations=stage.iterations,
            converged=stage.converged, duration_s=timing.duration_s, stretched=timing.stretched,
            timing_ms=timing_ms, min_clearance_m=stage.min_clearance_m, avoidance=stage.avoidance,
            goal_orientation_error_rad=angle, raw_goal_orientation_error_rad=stage.raw_orientation_error_rad,
            orientation=stage.orientation)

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

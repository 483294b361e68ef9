"""Wire requests -> core plan requests, core results -> wire replies. Pure functions, no zenoh.

A PlanQuery is checked against the model it names (c < K, len(z) = Z, len(start) = D, via points within
the T waypoints, constraints that contradict each other) before it is queued, so a stream is refused as
a whole and nothing that would break a batch reaches the planner.
"""

from __future__ import annotations

import itertools

import numpy as np

from atp.errors import InfeasibleConstraintsError, InvalidArgumentError
from atp.plan.obstacles import DEFAULT_CLEARANCE_M, Obstacle, check_count
from atp.plan.planner import PlanRequest, PlanResult
from atp.plan.constraints import (AXIS_TOLERANCE_RAD, ORIENTATION_TOLERANCE_RAD, Constraints, GoalAxis, GoalOrientation,
                                  ViaPoint)
from atp.plan.timing import MAX_DURATION_S, MIN_DURATION_S
from atp_client.wire import MAX_PLANS_PER_QUERY, PlanQuery, ViaPointSpec

from atp_service.registry import Entry
from atp_service.scenes import Scene, obstacle_from_spec


def _via_points(specs: list[ViaPointSpec], entry: Entry, goal: tuple[float, float, float] | None) -> tuple[ViaPoint, ...]:
    robot = entry.loaded.robot
    t_count = entry.planner.model.config.num_waypoints
    out, targets = [], {}
    for i, v in enumerate(specs):
        f = f"constraints.via_points.{i}"
        if v.index is not None and v.index > t_count - 1:
            raise InvalidArgumentError(f"{f}.index: {v.index} is outside 1..{t_count - 1}", field=f"{f}.index")
        if v.joints is not None and len(v.joints) != robot.dof:
            raise InvalidArgumentError(f"{f}.joints: expected {robot.dof} joint values, got {len(v.joints)}",
                                       field=f"{f}.joints")
        vp = ViaPoint(index=v.index, phase=v.phase, joints=tuple(v.joints) if v.joints is not None else None,
                      position=tuple(v.position) if v.position is not None else None, tolerance=v.tolerance)
        t = vp.waypoint(t_count)
        target = np.asarray(vp.position if vp.kind == "position" else vp.joints, dtype=np.float64)
        tol = vp.tol()
        # Two via points of one kind on one waypoint, or a hand position on the goal waypoint, must agree.
        if (t, vp.kind) in targets:
            other, other_tol, j = targets[(t, vp.kind)]
            if float(np.abs(other - target).max()) > other_tol + tol:
                raise InfeasibleConstraintsError(
                    f"{f} and constraints.via_points.{j} ask for different {vp.kind} at waypoint {t}", field=f)
        if t == t_count - 1 and goal is not None and vp.kind == "position":
            dist = float(np.linalg.norm(target - np.asarray(goal)))
            if dist > tol:
                raise InfeasibleConstraintsError(
                    f"{f} asks for a hand position {dist:.3f} m from the goal at the goal waypoint", field=f)
        targets[(t, vp.kind)] = (target, tol, i)
        out.append(vp)
    return tuple(out)


def plan_obstacles(query: PlanQuery, scenes: list[Scene]) -> tuple[Obstacle, ...]:
    """The obstacles a plan is checked against: the scenes' (service-wide, then the named one), then the
    request's own (`constraints.obstacles.<i>`). At most MAX_OBSTACLES together."""
    if not scenes and not query.constraints.obstacles:
        return ()
    own = tuple(obstacle_from_spec(o, f"constraints.obstacles.{i}") for i, o in enumerate(query.constraints.obstacles))
    out = tuple(o for s in scenes for o in s.obstacles) + own
    check_count(len(out))
    return out


def expand(query: PlanQuery, entry: Entry, scenes: list[Scene] = ()) -> list[PlanRequest]:
    """The plan requests one query stands for (one, or a stream's product codes x z values x goals),
    checked against the obstacles of `scenes` and of the request."""
    k, z_dim, dof = entry.planner.k, entry.planner.z_dim, entry.loaded.robot.dof
    try:
        c = query.code_index()
    except ValueError as e:
        raise InvalidArgumentError(str(e), field="c") from None
    if isinstance(query.c, list) and len(query.c) != k:
        raise InvalidArgumentError(f"c as a one-hot list must have {k} entries, got {len(query.c)}", field="c")
    if not 0 <= c < k:
        raise InvalidArgumentError(f"c must be a code index in 0..{k - 1}, got {c}", field="c")
    z = tuple(query.z) if query.z is not None else (0.0,) * z_dim
    if len(z) != z_dim:
        raise InvalidArgumentError(f"z must have {z_dim} entries, got {len(z)}", field="z")
    cons = query.constraints
    if cons.start is not None and len(cons.start) != dof:
        raise InvalidArgumentError(f"constraints.start must have {dof} joint values, got {len(cons.start)}",
                                   field="constraints.start")
    if query.duration_s is not None and not MIN_DURATION_S <= query.duration_s <= MAX_DURATION_S:
        raise InvalidArgumentError(f"duration_s must be in [{MIN_DURATION_S}, {MAX_DURATION_S}] s", field="duration_s")

    codes, zs, goals = [c], [z], [tuple(query.goal)] if query.goal is not None else []
    s = query.stream
    if s is not None:
        if s.codes is not None:
            codes = list(range(k)) if s.codes == "all" else list(s.codes)
            bad = [x for x in codes if x >= k]
            if bad:
                raise InvalidArgumentError(f"stream.codes {bad} outside 0..{k - 1}", field="stream.codes")
        if s.z_sweep is not None:
            ch = s.z_sweep.channel
            if ch >= z_dim:
                raise InvalidArgumentError(f"stream.z_sweep.channel must be in 0..{z_dim - 1}", field="stream.z_sweep.channel")
            zs = [z[:ch] + (float(v),) + z[ch + 1:] for v in s.z_sweep.values]
        if s.goals is not None:
            goals = [tuple(g) for g in s.goals]
    count = len(codes) * len(zs) * len(goals)
    if count > MAX_PLANS_PER_QUERY:
        raise InvalidArgumentError(f"the stream asks for {count} plans, at most {MAX_PLANS_PER_QUERY} per query",
                                   field="stream")
    start = tuple(cons.start) if cons.start is not None else None
    start_velocity = tuple(cons.start_velocity) if cons.start_velocity is not None else None
    obstacles = plan_obstacles(query, list(scenes))
    clearance = cons.clearance_m if cons.clearance_m is not None else DEFAULT_CLEARANCE_M
    orientation, axis = goal_orientation(cons.goal_orientation), goal_axis(cons.goal_axis)
    out = []
    vias_by_goal = {}
    for code, zz, goal in itertools.product(codes, zs, goals):
        if goal not in vias_by_goal:
            vias_by_goal[goal] = _via_points(cons.via_points, entry, goal)
        constraints = Constraints(start=start, start_velocity=start_velocity, start_phase=cons.start_phase,
                                  via_points=vias_by_goal[goal],
                                  joint_limits=cons.joint_limits,
                                  hold_orientation=cons.hold_orientation, obstacles=obstacles, clearance_m=clearance,
                                  goal_orientation=orientation, goal_axis=axis)
        out.append(PlanRequest(goal=goal, c=int(code), z=zz, constraints=constraints, project=query.project,
                               duration_s=query.duration_s, goal_tolerance_m=cons.goal_tolerance_m))
    return out


def plan_reply(result: PlanResult, req: PlanRequest, entry: Entry, index: int, count: int, instance: str,
               extra_timing_ms: dict, scenes: list[Scene] = ()) -> dict:
    """The wire dict of one plan (wire.PlanReply's fields), built directly: this is the hot path."""
    return {
        "wire_version": 1, "index": index, "count": count,
        "joint_names": list(entry.loaded.robot.joint_names),
        "positions": result.positions.tolist(),
        "velocities": result.velocities.tolist(),
        "time_from_start": result.time_from_start.tolist(),
        "duration_s": float(result.duration_s), "stretched": bool(result.stretched),
        "goal": [float(g) for g in req.goal],
        "goal_error_m": float(result.goal_error_m), "raw_goal_error_m": float(result.raw_goal_error_m),
        "via_errors": [float(v) for v in result.via_errors],
        "converged": bool(result.converged), "iterations": int(result.iterations),
        "c": int(result.c), "z": [float(v) for v in result.z],
        "model": {"name": entry.name, "version": entry.version},
        "instance": instance,
        "timing_ms": {**{k: float(v) for k, v in result.timing_ms.items()}, **extra_timing_ms},
        "min_clearance_m": None if result.min_clearance_m is None else float(result.min_clearance_m),
        "avoidance": result.avoidance,
        "scenes": [s.ref() for s in scenes],
        "goal_orientation_error_rad": _maybe_float(result.goal_orientation_error_rad),
        "raw_goal_orientation_error_rad": _maybe_float(result.raw_goal_orientation_error_rad),
        "goal_orientation": None if result.orientation is None else result.orientation.to_dict(),
    }


def _maybe_float(v) -> float | None:
    return None if v is None else float(v)


def goal_orientation(spec) -> GoalOrientation | None:
    """The wire's goal_orientation (quaternion or rpy, tolerance) as the planner's."""
    if spec is None:
        return None
    tol = ORIENTATION_TOLERANCE_RAD if spec.tolerance_rad is None else spec.tolerance_rad
    if spec.quaternion is not None:
        return GoalOrientation.from_quaternion(spec.quaternion, tol)
    return GoalOrientation.from_rpy(spec.rpy, tol)


def goal_axis(spec) -> GoalAxis | None:
    if spec is None:
        return None
    tol = AXIS_TOLERANCE_RAD if spec.tolerance_rad is None else spec.tolerance_rad
    return GoalAxis(tuple(spec.axis), tuple(spec.direction), tol)


def encode_reply(out: dict, entry: Entry, instance: str) -> dict:
    return {"wire_version": 1, "c": int(out["c"]), "c_probs": [float(p) for p in out["c_probs"]],
            "z": [float(v) for v in out["z"]], "predicted_goal": [float(v) for v in out["predicted_goal"]],
            "model": {"name": entry.name, "version": entry.version}, "instance": instance}

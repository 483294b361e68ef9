"""Plans from a moving state: constraints.start_velocity (needs start). The plan begins at the start with
that velocity, the decoded motion taken up from it; the executed Hermite curve keeps within the velocity
and joint limits; a start velocity past a limit is refused by field. constraints.start_phase: a replan
mid-motion goes on with the taught motion from that phase."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.interpolate import CubicHermiteSpline

from atp.constants import GOAL_TOLERANCE_M, PAPER_GOAL_M
from atp.errors import InvalidArgumentError
from atp.plan.constraints import Constraints, start_velocity_shape
from atp.plan.planner import Planner, PlanRequest
from atp.plan.timing import DEFAULT_DURATION_S, parametrize
from atp.store import load_model

FIRST_VELOCITY_TOL = 1e-6          # rad/s, the issue's
DENSE = 40                          # curve samples per segment for the limit checks


@pytest.fixture(scope="module")
def planner():
    return Planner(load_model("model_store", "lwr4-grasp"))


@pytest.fixture(scope="module")
def moving(planner):
    """The state 1.5 s into a plan of the paper's goal: its position and velocity."""
    first = planner.plan_batch([PlanRequest(goal=PAPER_GOAL_M, c=1)])[0]
    k = int(np.searchsorted(first.time_from_start, 1.5))
    return first.positions[k], first.velocities[k]


def curve(plan):
    """The Hermite curve an executor follows, sampled densely -> (positions, velocities) (N, D)."""
    spline = CubicHermiteSpline(plan.time_from_start, plan.positions, plan.velocities)
    t = np.linspace(0.0, plan.time_from_start[-1], DENSE * len(plan.time_from_start))
    return spline(t), spline(t, 1)


@pytest.mark.parametrize("goal", [PAPER_GOAL_M, (0.05, -0.65, 0.25), (-0.08, -0.72, 0.15)])
@pytest.mark.parametrize("duration", [None, 1.0, 2.5])
def test_a_plan_takes_up_a_moving_state(planner, moving, goal, duration):
    q, v = moving
    req = PlanRequest(goal=goal, c=1, duration_s=duration, constraints=Constraints(start=tuple(q), start_velocity=tuple(v)))
    plan = planner.plan_batch([req])[0]
    assert not isinstance(plan, Exception), plan
    np.testing.assert_array_equal(plan.positions[0], q)
    assert np.abs(plan.velocities[0] - v).max() < FIRST_VELOCITY_TOL
    assert plan.goal_error_m < GOAL_TOLERANCE_M
    pos, vel = curve(plan)
    robot = planner.robot
    assert (np.abs(vel) <= robot.velocity_limits * (1 + 1e-9)).all()
    assert ((pos >= robot.lower - 1e-9) & (pos <= robot.upper + 1e-9)).all()
    # no jolt at the start: the curve's velocity keeps on from v, as smooth as the rest of the plan
    step = np.abs(np.diff(vel, axis=0)).max(axis=1)
    assert step[:DENSE].max() <= 2.0 * step.max() + 1e-12


def test_a_start_velocity_speeds_the_short_plan_up_to_it(planner, moving):
    """A start speed above the planning share of a joint's limit (VELOCITY_LIMIT_FRACTION) is kept: that
    joint's bound becomes its start speed, and the duration stretches to whatever else needs it."""
    q, v = moving
    fast = np.where(np.arange(len(v)) == 0, 0.95 * planner.robot.velocity_limits * np.sign(v + 1e-12), v)
    plan = planner.plan_batch([PlanRequest(goal=PAPER_GOAL_M, c=1, duration_s=0.5, constraints=Constraints(
        start=tuple(q), start_velocity=tuple(fast)))])[0]
    assert not isinstance(plan, Exception), plan
    assert np.abs(plan.velocities[0] - fast).max() < FIRST_VELOCITY_TOL and plan.stretched
    _, vel = curve(plan)
    assert (np.abs(vel) <= planner.robot.velocity_limits * (1 + 1e-9)).all()


def test_the_timing_fixed_point(lwr4):
    """parametrize with a start velocity: the first tangent is it times the segment, the duration the
    fixed point; without one, exactly what it was (the same call with zeros)."""
    rng = np.random.default_rng(3)
    q = lwr4.home + np.cumsum(rng.normal(0, 0.03, size=(50, 7)), axis=0)
    plain = parametrize(q, lwr4.velocity_limits)
    v0 = rng.normal(0, 0.3, 7)
    moving = parametrize(q, lwr4.velocity_limits, start_velocity=v0)
    np.testing.assert_array_equal(moving.velocities[0], v0)
    np.testing.assert_array_equal(moving.velocities[1:], plain.velocities[1:] * plain.duration_s / moving.duration_s)
    assert moving.duration_s >= plain.duration_s - 1e-12
    assert plain.duration_s == DEFAULT_DURATION_S or plain.stretched


def test_the_start_velocity_shape():
    s = start_velocity_shape(50)
    assert s[0] == 0 and 0.8 < s[1] <= 1.0 and (s[20:] == 0).all() and (s >= 0).all()   # s(t) = t (1 - t/k)^2: slope 1 at 0


@pytest.mark.parametrize("make, field", [
    (lambda q, v: Constraints(start_velocity=tuple(v)), "constraints.start_velocity"),          # no start
    (lambda q, v: Constraints(start=tuple(q), start_velocity=tuple(v[:5])), "constraints.start_velocity"),
    (lambda q, v: Constraints(start=tuple(q), start_velocity=tuple(v * 0 + np.nan)), "constraints.start_velocity"),
    (lambda q, v: Constraints(start=tuple(q), start_velocity=tuple(v * 0 + 3.0)), "constraints.start_velocity"),
])
def test_bad_start_velocities_are_refused_by_field(planner, moving, make, field):
    q, v = moving
    try:
        cons = make(q, v)
    except InvalidArgumentError as e:           # refused when the constraints are made
        assert e.field == field
        return
    res = planner.plan_batch([PlanRequest(goal=PAPER_GOAL_M, c=1, constraints=cons)])[0]
    assert isinstance(res, InvalidArgumentError) and res.field == field, res
    if "3.0" in repr(cons.start_velocity):
        assert "past its limit" in res.message


# --- start_phase: going on with the taught motion mid-way -------------------------------------------------
PHASE_REMAINDER_RMS_RAD = 0.01     # the replan of an unchanged goal against the rest of the plan it replaces
PHASE_GOAL_MOVE_M = np.array([0.03, 0.0, 0.0])


def curve_at(plan, times: np.ndarray) -> np.ndarray:
    """The plan's Hermite curve at times (N,) s, held at its end after it -> (N, D)."""
    spline = CubicHermiteSpline(plan.time_from_start, plan.positions, plan.velocities)
    return spline(np.clip(times, 0.0, plan.time_from_start[-1]))


@pytest.mark.parametrize("t0", [1.0, 2.0, 3.0])
def test_a_replan_from_its_phase_goes_on_with_the_motion(planner, t0):
    """The same goal replanned at time t0 from the plan's own state, at phase t0 / duration, in the time that
    remains: it is the rest of that plan (within 0.01 rad RMS); replanned as a whole motion from there it is not."""
    first = planner.plan_batch([PlanRequest(goal=PAPER_GOAL_M, c=1)])[0]
    spline = CubicHermiteSpline(first.time_from_start, first.positions, first.velocities)
    q, qd = spline(t0), spline(t0, 1)
    rest = first.duration_s - t0
    cons = dict(start=tuple(q), start_velocity=tuple(qd))
    phased, whole = planner.plan_batch([
        PlanRequest(goal=PAPER_GOAL_M, c=1, duration_s=rest,
                    constraints=Constraints(**cons, start_phase=t0 / first.duration_s)),
        PlanRequest(goal=PAPER_GOAL_M, c=1, duration_s=rest, constraints=Constraints(**cons))])
    for plan in (phased, whole):
        assert not isinstance(plan, Exception), plan
        assert plan.goal_error_m < GOAL_TOLERANCE_M
        assert np.abs(plan.velocities[0] - qd).max() < FIRST_VELOCITY_TOL
    assert phased.duration_s == pytest.approx(rest)
    times = np.linspace(0.0, rest, 200)
    rest_of_first = curve_at(first, t0 + times)
    rms = [float(np.sqrt(np.mean((curve_at(p, times) - rest_of_first) ** 2))) for p in (phased, whole)]
    assert rms[0] < PHASE_REMAINDER_RMS_RAD < rms[1], rms


def test_a_moved_goal_from_its_phase_stays_within_the_limits(planner):
    first = planner.plan_batch([PlanRequest(goal=PAPER_GOAL_M, c=1)])[0]
    spline = CubicHermiteSpline(first.time_from_start, first.positions, first.velocities)
    t0 = 1.5
    plan = planner.plan_batch([PlanRequest(
        goal=tuple(np.asarray(PAPER_GOAL_M) + PHASE_GOAL_MOVE_M), c=1, duration_s=first.duration_s - t0,
        constraints=Constraints(start=tuple(spline(t0)), start_velocity=tuple(spline(t0, 1)),
                                start_phase=t0 / first.duration_s))])[0]
    assert not isinstance(plan, Exception), plan
    assert plan.goal_error_m < GOAL_TOLERANCE_M
    q, qd = curve(plan)
    assert np.all(np.abs(qd) <= planner.robot.velocity_limits * (1 + 1e-6))
    assert planner.robot.within_limits(q).all()


@pytest.mark.parametrize("kwargs, match", [
    (dict(start_phase=0.5), "needs constraints.start"),
    (dict(start=(0.0,) * 7, start_phase=1.0), r"in \[0, 0.98\]"),
    (dict(start=(0.0,) * 7, start_phase=-0.1), r"in \[0, 0.98\]"),
    (dict(start=(0.0,) * 7, start_phase=float("nan")), r"in \[0, 0.98\]"),
])
def test_bad_start_phases_are_refused_by_field(kwargs, match):
    with pytest.raises(InvalidArgumentError, match=match) as e:
        Constraints(**kwargs)
    assert e.value.field == "constraints.start_phase"

"""Plans from a moving state: constraints.start_velocity (needs start). The plan begins at the start with
that velocity, the decoded motion taken up from it; the executed Hermite curve keeps within the velocity
and joint limits; a start velocity past a limit is refused by field."""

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

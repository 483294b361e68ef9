"""The planner (decode -> project -> time-parametrize) and the time parametrization."""

import numpy as np
import pytest
import torch

from atp.constants import GOAL_TOLERANCE_M, PAPER_GOAL_M
from atp.errors import InvalidArgumentError, UnreachableGoalError
from atp.plan.decode import NumpyDecoder
from atp.plan.planner import PlanRequest, Planner
from atp.plan.constraints import Constraints
from atp.store import load_model
from atp.plan.timing import VELOCITY_LIMIT_FRACTION, parametrize

DECODER_AGREEMENT_RAD = 1e-5     # float64 numpy against the float32 torch model


@pytest.fixture(scope="module")
def planner():
    return Planner(load_model("model_store", "lwr4-grasp"))


def test_numpy_decoder_matches_the_model(planner):
    rng = np.random.default_rng(0)
    goals = rng.uniform([-0.15, -0.75, 0.05], [0.15, -0.55, 0.35], size=(16, 3))
    codes = rng.integers(0, 4, 16)
    z = rng.standard_normal((16, 5))
    ref = planner.model.decode(torch.as_tensor(goals, dtype=torch.float32),
                               torch.nn.functional.one_hot(torch.as_tensor(codes), 4).float(),
                               torch.as_tensor(z, dtype=torch.float32)).double().numpy()
    np.testing.assert_allclose(NumpyDecoder(planner.model)(goals, codes, z), ref, atol=DECODER_AGREEMENT_RAD)


def test_plan_batch_mixes_good_and_bad_requests(planner):
    reqs = [PlanRequest(goal=PAPER_GOAL_M, c=k) for k in range(4)]
    reqs += [PlanRequest(goal=(0.0, -0.7, 3.0), c=0), PlanRequest(goal=PAPER_GOAL_M, c=9),
             PlanRequest(goal=(0.0, float("nan"), 0.2), c=0), PlanRequest(goal=PAPER_GOAL_M, c=0, z=(1.0, 2.0)),
             PlanRequest(goal=PAPER_GOAL_M, c=1, project=False)]
    out = planner.plan_batch(reqs)
    for k in range(4):
        r = out[k]
        assert r.goal_error_m < GOAL_TOLERANCE_M and r.c == k and r.converged
        assert r.positions.shape == (50, 7) and r.velocities.shape == (50, 7) and r.time_from_start.shape == (50,)
        assert r.raw_goal_error_m > r.goal_error_m
    assert isinstance(out[4], UnreachableGoalError) and out[4].field == "goal"
    assert isinstance(out[5], InvalidArgumentError) and out[5].field == "c"
    assert isinstance(out[6], InvalidArgumentError) and out[6].field == "goal"
    assert isinstance(out[7], InvalidArgumentError) and out[7].field == "z"
    raw = out[8]
    assert not raw.converged and raw.goal_error_m == pytest.approx(raw.raw_goal_error_m)
    assert raw.goal_error_m == pytest.approx(
        np.linalg.norm(planner.robot.fk(raw.positions[-1]) - np.array(PAPER_GOAL_M)), abs=1e-12)


def test_projected_plans_start_at_home_exactly(planner):
    for r in planner.plan_batch([PlanRequest(goal=PAPER_GOAL_M, c=k) for k in range(4)]):
        np.testing.assert_allclose(r.positions[0], planner.robot.home, atol=1e-12)


def test_plan_from_a_start_configuration(planner):
    start = planner.robot.home + 0.05
    r = planner.plan_batch([PlanRequest(goal=PAPER_GOAL_M, c=0, constraints=Constraints(start=tuple(start)))])[0]
    np.testing.assert_allclose(r.positions[0], start, atol=1e-12)
    assert r.goal_error_m < GOAL_TOLERANCE_M


def test_time_parametrization_respects_velocity_limits(lwr4):
    demo = np.load("model_store/demos/paper_grasps_lwr4.npz")["positions"][0]
    fast = parametrize(demo, lwr4.velocity_limits, duration_s=0.2)
    assert fast.stretched and fast.duration_s > 0.2
    seg = np.abs(np.diff(demo, axis=0)) / np.diff(fast.time_from_start)[:, None]
    assert np.all(seg <= VELOCITY_LIMIT_FRACTION * lwr4.velocity_limits + 1e-9)
    assert np.all(np.abs(fast.velocities) <= VELOCITY_LIMIT_FRACTION * lwr4.velocity_limits + 1e-9)
    slow = parametrize(demo, lwr4.velocity_limits, duration_s=10.0)
    assert not slow.stretched and slow.duration_s == 10.0
    np.testing.assert_allclose(slow.time_from_start[[0, -1]], [0.0, 10.0])
    np.testing.assert_array_equal(slow.velocities[[0, -1]], 0.0)
    with pytest.raises(InvalidArgumentError, match="duration_s"):
        parametrize(demo, lwr4.velocity_limits, duration_s=-1.0)


def test_velocities_stay_within_limits_between_waypoints_on_the_hermite_curve(lwr4):
    """Executors follow the cubic Hermite curve through the waypoints and their velocities; on a jagged
    trajectory it moves faster between waypoints than any chord: the duration accounts for that."""
    from scipy.interpolate import CubicHermiteSpline

    rng = np.random.default_rng(3)
    jagged = lwr4.home + np.cumsum(rng.normal(0, 0.05, size=(50, 7)) * (rng.random((50, 1)) < 0.2), axis=0)
    jagged[10:14, 3] += [0.2, -0.2, 0.2, -0.2]
    timing = parametrize(jagged, lwr4.velocity_limits, duration_s=0.5)
    curve = CubicHermiteSpline(timing.time_from_start, jagged, timing.velocities)
    t = np.linspace(0, timing.duration_s, 20001)
    peak = np.abs(curve(t, 1)).max(axis=0)
    assert np.all(peak <= VELOCITY_LIMIT_FRACTION * lwr4.velocity_limits * (1 + 1e-6))
    # ... and is tight: the binding joint reaches the limit fraction (to the sampling's resolution).
    assert np.max(peak / (VELOCITY_LIMIT_FRACTION * lwr4.velocity_limits)) > 0.999


def test_hermite_position_range_is_the_curves(lwr4):
    """hermite_position_range against the curve sampled densely (scipy's Hermite spline), random segments:
    the range holds every sample and is reached to the sampling's resolution."""
    from scipy.interpolate import CubicHermiteSpline

    from atp.plan.timing import hermite_position_range
    rng = np.random.default_rng(5)
    positions = rng.normal(0, 0.3, size=(40, 3))
    tangents = rng.normal(0, 0.5, size=(40, 3))
    tangents[::7] = 0.0                                     # flat ends, and segments whose velocity is linear
    low, high = hermite_position_range(positions, tangents)
    s = np.linspace(0, 1, 4001)
    curve = CubicHermiteSpline(np.arange(40.0), positions, tangents)
    for k in range(39):
        x = curve(k + s)
        assert np.all(x >= low[k] - 1e-12) and np.all(x <= high[k] + 1e-12)
        np.testing.assert_allclose(x.min(axis=0), low[k], atol=1e-6)
        np.testing.assert_allclose(x.max(axis=0), high[k], atol=1e-6)


def test_the_executed_curve_keeps_within_the_joint_limits(lwr4):
    """A motion that runs up to 1 mm below a joint limit and stays there: with central-difference
    velocities the Hermite curve an executor follows overshoots that waypoint past the limit; given the
    limits, parametrize slows the motion there so that the curve stays within them (densely checked), within
    the velocity limits too, and leaves the velocities elsewhere as they were."""
    from scipy.interpolate import CubicHermiteSpline

    q = np.tile(lwr4.home, (50, 1))
    top = lwr4.upper[1] - 1e-3
    q[:21, 1] = np.linspace(top - 1.2, top, 21)             # 0.06 rad a waypoint up to the margin ...
    q[21:, 1] = top - 5e-4 * np.arange(1, 30)               # ... then a slow drift back
    t = np.linspace(0, 1, 20001)

    def peak_position(timing):
        curve = CubicHermiteSpline(timing.time_from_start, q, timing.velocities)
        return curve(t * timing.duration_s)[:, 1].max()

    free = parametrize(q, lwr4.velocity_limits)
    assert peak_position(free) > lwr4.upper[1] + 1e-3          # the overshoot this guards against
    kept = parametrize(q, lwr4.velocity_limits, None, lwr4.lower, lwr4.upper)
    assert peak_position(kept) <= lwr4.upper[1]
    curve = CubicHermiteSpline(kept.time_from_start, q, kept.velocities)
    speed = np.abs(curve(t * kept.duration_s, 1)).max(axis=0)
    assert np.all(speed <= VELOCITY_LIMIT_FRACTION * lwr4.velocity_limits * (1 + 1e-6))
    assert kept.duration_s == free.duration_s
    changed = np.flatnonzero(np.any(kept.velocities != free.velocities, axis=1))
    assert 0 < len(changed) and set(changed) <= set(range(18, 24))     # only around the waypoint at the limit
    # without the limits (a plan with joint limits off) the velocities are the central differences
    dt = free.duration_s / 49
    np.testing.assert_allclose(free.velocities[1:-1], (q[2:] - q[:-2]) / (2 * dt), rtol=1e-12, atol=1e-15)


def test_the_compiled_timing_is_the_numpy_formulas(lwr4):
    """parametrize runs atp.kernels.timing.hermite_timing: its tangents and shortest duration against the
    numpy functions it compiles (central_tangents, limit_tangents, minimum_duration), on random motions
    and on motions pushed against the joint limits, with and without the limits."""
    from atp.plan.timing import central_tangents, limit_tangents, minimum_duration
    from atp.kernels.timing import hermite_timing

    rng = np.random.default_rng(11)
    speed = VELOCITY_LIMIT_FRACTION * lwr4.velocity_limits
    changed = 0
    for k in range(60):
        q = lwr4.home + np.cumsum(rng.normal(0, 0.04, size=(50, 7)), axis=0)
        if k % 2:
            q = np.clip(q * 3, lwr4.lower + 1e-3, lwr4.upper - 1e-3)     # runs along and into the limits
        for limited in (False, True):
            ref = central_tangents(q)
            if limited:
                ref = limit_tangents(q, ref, lwr4.lower, lwr4.upper)
                changed += not np.array_equal(ref, central_tangents(q))
            m, per_segment = hermite_timing(q, speed, lwr4.lower, lwr4.upper, limited, 20, np.zeros(7))
            np.testing.assert_array_equal(m, ref)
            assert per_segment * 49 == minimum_duration(q, lwr4.velocity_limits, tangents=ref)
    assert changed >= 5                     # the limits did change the tangents of several (8 of the 30)

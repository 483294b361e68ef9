"""Time parametrization for execution: waypoint times and velocities within the joint velocity limits.

Waypoints are equally spaced in time (the decoder reproduces the demonstrations' own timing, which is
equally spaced samples of a taught motion), with central-difference velocities: an executor follows the
cubic Hermite curve through them (the simulator does, and checks it densely). Given the joint limits, the
velocities are reduced where that curve would leave them between two waypoints within them (a waypoint
near a limit with the motion swinging through it: the curve overshoots the waypoints; measured on the
obstacle benchmark's plans, 11 of 95 by up to 35 mrad, which the simulator refuses). The shortest duration
keeps every joint's velocity along the curve, between waypoints too, within VELOCITY_LIMIT_FRACTION of
its limit; a requested duration shorter than that is stretched, and the result says so. Shapes: positions
(T, D) rad; velocities (T, D) rad/s; times (T,) s; tangents (T, D) rad per segment (a velocity times the
segment's duration).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from atp.kernels import timing as timing_kernels
from atp.errors import InvalidArgumentError

VELOCITY_LIMIT_FRACTION = 0.9       # plan at most this share of each joint's velocity limit
DEFAULT_DURATION_S = 4.0            # when no duration is asked for (stretched if too fast)
MIN_DURATION_S = 0.1
MAX_DURATION_S = 600.0
START_ITERATIONS = 20               # of the duration's fixed point with a start velocity
START_FIXED_POINT_TOLERANCE = 1e-9  # relative, of the segment duration


@dataclass(frozen=True)
class Timing:
    time_from_start: np.ndarray
    velocities: np.ndarray
    duration_s: float
    requested_duration_s: float | None
    stretched: bool


def central_tangents(positions: np.ndarray) -> np.ndarray:
    """Central-difference tangents of positions (T, D), zero at both ends -> (T, D) rad per segment."""
    m = np.zeros_like(positions)
    if positions.shape[0] > 2:
        m[1:-1] = (positions[2:] - positions[:-2]) / 2
    return m


def _coefficients(positions: np.ndarray, m: np.ndarray):
    """The velocity q'(s) = a s^2 + b s + c on each segment (s in [0, 1]) of the cubic Hermite curve through
    positions (T, D) with tangents m (T, D): a = 6(p0 - p1) + 3(m0 + m1), b = -6(p0 - p1) - 4 m0 - 2 m1,
    c = m0 -> (a, b, c), each (T-1, D); the position is q(s) = p0 + c s + b s^2 / 2 + a s^3 / 3."""
    p0, p1, m0, m1 = positions[:-1], positions[1:], m[:-1], m[1:]
    a = 6 * (p0 - p1) + 3 * (m0 + m1)
    b = -6 * (p0 - p1) - 4 * m0 - 2 * m1
    return a, b, m0


def hermite_peak_rates(positions: np.ndarray, tangents: np.ndarray | None = None) -> np.ndarray:
    """Largest |dq/ds| on each segment of the cubic Hermite curve through positions (T, D) with tangents
    (T, D) (default: central_tangents), s the segment's own parameter in [0, 1] -> (T-1, D) rad.

    Its largest magnitude is at an end or at the vertex s = -b / 2a of q'(s) (_coefficients). With the
    central tangents it is never below the chord |p1 - p0|, which it equals on straight runs."""
    m = central_tangents(positions) if tangents is None else tangents
    a, b, c = _coefficients(positions, m)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(np.abs(a) > 1e-300, -b / (2 * a), 0.0)
    s = np.clip(s, 0.0, 1.0)
    vertex = np.abs(a * s**2 + b * s + c)
    return np.maximum.reduce([np.abs(m[:-1]), np.abs(m[1:]), vertex])


def hermite_position_range(positions: np.ndarray, tangents: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The lowest and highest position on each segment of the cubic Hermite curve through positions (T, D)
    with tangents (T, D): at its ends or where q'(s) = 0 inside (_coefficients) -> (low, high), (T-1, D)."""
    a, b, c = _coefficients(positions, tangents)
    p0, p1 = positions[:-1], positions[1:]
    low, high = np.minimum(p0, p1), np.maximum(p0, p1)
    with np.errstate(divide="ignore", invalid="ignore"):
        disc = b * b - 4 * a * c
        root = np.sqrt(np.maximum(disc, 0.0))
        linear = np.abs(a) <= 1e-12 * (np.abs(b) + np.abs(c) + 1e-300)
        candidates = [np.where(linear, -c / b, (-b - root) / (2 * a)), np.where(linear, np.nan, (-b + root) / (2 * a))]
    for s in candidates:
        inside = (s > 0) & (s < 1) & ((disc >= 0) | linear)
        s = np.where(inside, s, 0.0)
        q = p0 + c * s + b * s * s / 2 + a * s**3 / 3
        low = np.where(inside, np.minimum(low, q), low)
        high = np.where(inside, np.maximum(high, q), high)
    return low, high


_DEVIATION_BOUND = timing_kernels.DEVIATION_BOUND   # a tangent's largest deviation from the chord's smoothstep
TANGENT_HALVINGS = 20       # then a tangent that still takes the curve past a limit is set to zero


def limit_tangents(positions: np.ndarray, tangents: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """The tangents (T, D), reduced so that the Hermite curve through positions (T, D) stays within
    [lower, upper] (D,) on every segment whose two waypoints are within them: the end tangents of each
    segment and joint that leaves them are halved (at most TANGENT_HALVINGS times, then zeroed: with zero
    tangents a segment moves monotonically between its waypoints) until none does. Unchanged (the same
    array) when the curve keeps within the limits, which a cheap bound usually shows."""
    p0, p1 = positions[:-1], positions[1:]
    spread = (np.abs(tangents[:-1]) + np.abs(tangents[1:])) * _DEVIATION_BOUND
    if (np.minimum(p0, p1) - spread >= lower).all() and (np.maximum(p0, p1) + spread <= upper).all():
        return tangents
    m = tangents.copy()
    inside = (positions >= lower) & (positions <= upper)
    checked = inside[:-1] & inside[1:]                     # (T-1, D) segments the limits apply to
    for halving in range(TANGENT_HALVINGS + 1):
        low, high = hermite_position_range(positions, m)
        out = checked & ((low < lower) | (high > upper))
        if not out.any():
            break
        factor = 0.5 if halving < TANGENT_HALVINGS else 0.0
        seg, joint = np.nonzero(out)
        m[seg, joint] *= factor
        m[seg + 1, joint] *= factor
    return m


def minimum_duration(positions: np.ndarray, velocity_limits: np.ndarray,
                     fraction: float = VELOCITY_LIMIT_FRACTION, tangents: np.ndarray | None = None) -> float:
    """Shortest duration (s) of equally spaced waypoints (T, D) whose Hermite curve (tangents (T, D),
    default central_tangents) stays within `fraction` of the velocity limits (D,) rad/s everywhere: a
    segment lasts duration / (T - 1), so its peak velocity is hermite_peak_rates * (T - 1) / duration."""
    rates = hermite_peak_rates(positions, tangents)                # (T-1, D) rad per segment parameter
    per_segment = (rates / (fraction * velocity_limits)).max()      # s per segment
    return float(per_segment * (positions.shape[0] - 1))


def parametrize(positions: np.ndarray, velocity_limits: np.ndarray, duration_s: float | None = None,
                lower: np.ndarray | None = None, upper: np.ndarray | None = None,
                start_velocity: np.ndarray | None = None) -> Timing:
    """Times and velocities for positions (T, D); with the joint limits lower, upper (D,) rad, the curve
    between two waypoints within them stays within them (limit_tangents); with start_velocity (D,) rad/s
    the first waypoint's velocity is exactly it (a plan from a moving state; each joint's speed bound is
    then at least its start speed). Computed by atp.kernels.timing.hermite_timing, the compiled
    central_tangents, limit_tangents and minimum_duration; with a start velocity, whose first tangent is that
    velocity times the segment duration, the duration is the fixed point of duration -> max(wanted,
    shortest) (START_ITERATIONS at most, then the shortest found)."""
    if duration_s is not None and not (MIN_DURATION_S <= duration_s <= MAX_DURATION_S):
        raise InvalidArgumentError(f"duration_s must be in [{MIN_DURATION_S}, {MAX_DURATION_S}] s, got {duration_s}",
                                   field="duration_s")
    t_count = positions.shape[0]
    limited = lower is not None and upper is not None
    dof = positions.shape[1]
    q = np.ascontiguousarray(positions, dtype=np.float64)
    if not q.flags.writeable:
        q = q.copy()                    # (numba compiles another version for read-only arrays)
    speed = VELOCITY_LIMIT_FRACTION * np.asarray(velocity_limits, dtype=np.float64)
    v0 = np.zeros(dof) if start_velocity is None else np.asarray(start_velocity, dtype=np.float64)
    speed = np.maximum(speed, np.abs(v0))
    lo = np.asarray(lower if limited else np.zeros(dof), dtype=np.float64)
    hi = np.asarray(upper if limited else np.zeros(dof), dtype=np.float64)
    wanted = DEFAULT_DURATION_S if duration_s is None else float(duration_s)
    segment = wanted / (t_count - 1)
    for _ in range(START_ITERATIONS if start_velocity is not None else 1):
        # central_tangents, limit_tangents and minimum_duration's segment time, compiled into one loop
        m, per_segment = timing_kernels.hermite_timing(q, speed, lo, hi, limited, TANGENT_HALVINGS, v0 * segment)
        if per_segment <= segment * (1 + START_FIXED_POINT_TOLERANCE):
            break
        segment = per_segment
    shortest = float(per_segment * (t_count - 1))
    duration = max(wanted if segment == wanted / (t_count - 1) else segment * (t_count - 1), shortest)
    times = np.linspace(0.0, duration, t_count)
    vel = m / (duration / (t_count - 1)) if t_count > 1 else np.zeros_like(positions)
    if start_velocity is not None:
        vel[0] = v0                     # m[0] / segment, up to the rounding of the division
    return Timing(time_from_start=times, velocities=vel, duration_s=duration, requested_duration_s=duration_s,
                  stretched=duration > wanted * (1 + 1e-12))

"""Time parametrization for execution: waypoint times and velocities within the joint velocity limits.

Waypoints are equally spaced in time (the decoder reproduces the demonstrations' own timing, which is
equally spaced samples of a taught motion), with central-difference velocities: an executor follows the
cubic Hermite curve through them (the simulator does, and checks it densely). The shortest duration
keeps every joint's velocity along that curve, between waypoints too, within VELOCITY_LIMIT_FRACTION of
its limit; a requested duration shorter than that is stretched, and the result says so. Shapes: positions (T, D) rad; velocities (T, D) rad/s; times (T,) s.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from atp.errors import InvalidArgumentError

VELOCITY_LIMIT_FRACTION = 0.9       # plan at most this share of each joint's velocity limit
DEFAULT_DURATION_S = 4.0            # when no duration is asked for (stretched if too fast)
MIN_DURATION_S = 0.1
MAX_DURATION_S = 600.0


@dataclass(frozen=True)
class Timing:
    time_from_start: np.ndarray
    velocities: np.ndarray
    duration_s: float
    requested_duration_s: float | None
    stretched: bool


def hermite_peak_rates(positions: np.ndarray) -> np.ndarray:
    """Largest |dq/ds| on each segment of the cubic Hermite curve through positions (T, D) with
    central-difference tangents (zero at both ends), s the segment's own parameter in [0, 1] -> (T-1, D) rad.

    On a segment q'(s) = a s^2 + b s + c with a = 6(p0 - p1) + 3(m0 + m1), b = -6(p0 - p1) - 4 m0 - 2 m1,
    c = m0 (tangents m per unit s): its largest magnitude is at an end or at the vertex s = -b / 2a.
    It is never below the chord |p1 - p0|, which it equals on straight runs."""
    m = np.zeros_like(positions)
    if positions.shape[0] > 2:
        m[1:-1] = (positions[2:] - positions[:-2]) / 2
    p0, p1, m0, m1 = positions[:-1], positions[1:], m[:-1], m[1:]
    a = 6 * (p0 - p1) + 3 * (m0 + m1)
    b = -6 * (p0 - p1) - 4 * m0 - 2 * m1
    c = m0
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(np.abs(a) > 1e-300, -b / (2 * a), 0.0)
    s = np.clip(s, 0.0, 1.0)
    vertex = np.abs(a * s**2 + b * s + c)
    return np.maximum.reduce([np.abs(m0), np.abs(m1), vertex])


def minimum_duration(positions: np.ndarray, velocity_limits: np.ndarray,
                     fraction: float = VELOCITY_LIMIT_FRACTION) -> float:
    """Shortest duration (s) of equally spaced waypoints (T, D) whose Hermite curve stays within
    `fraction` of the velocity limits (D,) rad/s everywhere: a segment lasts duration / (T - 1), so
    its peak velocity is hermite_peak_rates * (T - 1) / duration."""
    rates = hermite_peak_rates(positions)                          # (T-1, D) rad per segment parameter
    per_segment = (rates / (fraction * velocity_limits)).max()      # s per segment
    return float(per_segment * (positions.shape[0] - 1))


def parametrize(positions: np.ndarray, velocity_limits: np.ndarray, duration_s: float | None = None) -> Timing:
    """Times and velocities for positions (T, D)."""
    if duration_s is not None and not (MIN_DURATION_S <= duration_s <= MAX_DURATION_S):
        raise InvalidArgumentError(f"duration_s must be in [{MIN_DURATION_S}, {MAX_DURATION_S}] s, got {duration_s}",
                                   field="duration_s")
    t_count = positions.shape[0]
    shortest = minimum_duration(positions, velocity_limits)
    wanted = DEFAULT_DURATION_S if duration_s is None else float(duration_s)
    duration = max(wanted, shortest)
    times = np.linspace(0.0, duration, t_count)
    vel = np.zeros_like(positions)
    if t_count > 2:
        dt = duration / (t_count - 1)
        vel[1:-1] = (positions[2:] - positions[:-2]) / (2 * dt)
    return Timing(time_from_start=times, velocities=vel, duration_s=duration, requested_duration_s=duration_s,
                  stretched=duration > wanted)

"""Time parametrization for execution: waypoint times and velocities within the joint velocity limits.

Waypoints are equally spaced in time (the decoder reproduces the demonstrations' own timing, which is
equally spaced samples of a taught motion). The shortest duration keeps every joint's finite-difference
velocity within VELOCITY_LIMIT_FRACTION of its limit; a requested duration shorter than that is
stretched, and the result says so. Shapes: positions (T, D) rad; velocities (T, D) rad/s; times (T,) s.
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


def minimum_duration(positions: np.ndarray, velocity_limits: np.ndarray,
                     fraction: float = VELOCITY_LIMIT_FRACTION) -> float:
    """Shortest duration (s) of equally spaced waypoints whose velocities stay within the limits.

    Velocities are central differences inside and zero at both ends; the binding constraint is the
    largest per-segment change, the central difference being their average."""
    steps = np.abs(np.diff(positions, axis=0))                     # (T-1, D) rad per segment
    per_segment = (steps / (fraction * velocity_limits)).max()      # s per segment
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

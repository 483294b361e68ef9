"""Compiled kernel (numba) of the time parametrization (atp/plan/timing.py): the waypoint tangents of the cubic
Hermite curve an executor follows, reduced where the curve would leave the joint limits, and the shortest
segment duration that keeps the curve's velocities within the limits.

The formulas are atp.plan.timing's numpy functions (central_tangents, limit_tangents, hermite_position_range,
hermite_peak_rates, minimum_duration), the same arithmetic in the same order; tests compare them. One
loop over the T x D segment values: numpy's per-call overhead was most of a parametrization (~25 small
calls, 33 us a plan; with the joint-limit check, 41 us), compiled it is a few microseconds. Compiled on
first use, cached on disk (numba's `cache=True`; `warm_up()`); releases the GIL.

Shapes: positions, tangents (T, D) rad, a tangent per segment parameter (a velocity times the segment's
duration); lower, upper, speed (D,).
"""

from __future__ import annotations

import numpy as np
from numba import njit

# A tangent's deviation from the chord's smoothstep is at most 4/27 of it (max of s (1 - s)^2 on [0, 1])
DEVIATION_BOUND = 4.0 / 27.0


@njit(cache=True, nogil=True)
def _velocity(p0, p1, m0, m1):
    """The velocity q'(s) = a s^2 + b s + c of one Hermite segment, c = m0 -> (a, b) (atp.plan.timing._coefficients)."""
    return 6 * (p0 - p1) + 3 * (m0 + m1), -6 * (p0 - p1) - 4 * m0 - 2 * m1


@njit(cache=True, nogil=True)
def _extreme(p0, p1, a, b, c, s, low, high):
    """(low, high) widened by the segment's position at s when 0 < s < 1: q(s) = p0 + c s + b s^2/2 + a s^3/3."""
    if 0.0 < s < 1.0:
        q = p0 + c * s + b * s * s / 2 + a * s**3 / 3
        low = min(low, q)
        high = max(high, q)
    return low, high


@njit(cache=True, nogil=True)
def segment_range(p0, p1, m0, m1):
    """The lowest and highest position of one Hermite segment from p0 to p1 with end tangents m0, m1:
    atp.plan.timing.hermite_position_range for one segment (its ends, or where q'(s) = 0 inside)."""
    a, b = _velocity(p0, p1, m0, m1)
    c = m0
    low, high = min(p0, p1), max(p0, p1)
    if abs(a) <= 1e-12 * (abs(b) + abs(c) + 1e-300):
        if b != 0.0:
            low, high = _extreme(p0, p1, a, b, c, -c / b, low, high)
    else:
        disc = b * b - 4 * a * c
        if disc >= 0.0:
            root = np.sqrt(disc)
            low, high = _extreme(p0, p1, a, b, c, (-b - root) / (2 * a), low, high)
            low, high = _extreme(p0, p1, a, b, c, (-b + root) / (2 * a), low, high)
    return low, high


@njit(cache=True, nogil=True)
def hermite_timing(positions, speed, lower, upper, limited, halvings, start_tangent):
    """The tangents (T, D) of the Hermite curve through positions (T, D) and the shortest segment duration
    (s) keeping its velocity within speed (D,) rad/s (VELOCITY_LIMIT_FRACTION of the limits): the central
    differences (zero at both ends, but start_tangent (D,) at the first waypoint: a moving start); with
    limited, each joint's end tangents of the segments whose curve leaves [lower, upper] (both waypoints
    within them) halved, pass after pass, at most `halvings` times, then zeroed, the first waypoint's given
    tangent excepted (atp.plan.timing.limit_tangents); then the segments' peak rates
    (atp.plan.timing.hermite_peak_rates) over speed, their largest."""
    t_count, dof = positions.shape
    m = np.zeros((t_count, dof))
    for j in range(dof):
        m[0, j] = start_tangent[j]
    for t in range(1, t_count - 1):
        for j in range(dof):
            m[t, j] = (positions[t + 1, j] - positions[t - 1, j]) / 2
    if limited:
        out = np.zeros(t_count - 1, dtype=np.bool_)
        for j in range(dof):
            lo, hi = lower[j], upper[j]
            for halving in range(halvings + 1):
                any_out = False
                for t in range(t_count - 1):
                    p0, p1 = positions[t, j], positions[t + 1, j]
                    out[t] = False
                    if not (lo <= p0 <= hi and lo <= p1 <= hi):
                        continue
                    spread = (abs(m[t, j]) + abs(m[t + 1, j])) * DEVIATION_BOUND
                    if min(p0, p1) - spread >= lo and max(p0, p1) + spread <= hi:
                        continue
                    low, high = segment_range(p0, p1, m[t, j], m[t + 1, j])
                    if low < lo or high > hi:
                        out[t] = True
                        any_out = True
                if not any_out:
                    break
                factor = 0.5 if halving < halvings else 0.0
                for t in range(t_count - 1):
                    if out[t] and (t > 0 or start_tangent[j] == 0.0):
                        m[t, j] *= factor
                for t in range(t_count - 1):
                    if out[t]:
                        m[t + 1, j] *= factor
    per_segment = 0.0
    for t in range(t_count - 1):
        for j in range(dof):
            p0, p1, m0, m1 = positions[t, j], positions[t + 1, j], m[t, j], m[t + 1, j]
            a, b = _velocity(p0, p1, m0, m1)
            s = -b / (2 * a) if abs(a) > 1e-300 else 0.0
            s = min(max(s, 0.0), 1.0)
            rate = max(abs(m0), abs(m1), abs(a * s**2 + b * s + m0))
            per_segment = max(per_segment, rate / speed[j])
    return m, per_segment


def warm_up() -> None:
    """Compile (or load from numba's cache) the kernel, on tiny inputs."""
    q = np.array([[0.0, 0.0], [0.5, 0.9], [0.0, 0.99]])
    for limited in (False, True):
        hermite_timing(q, np.ones(2), np.full(2, -1.0), np.ones(2), limited, 2, np.zeros(2))

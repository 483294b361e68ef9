"""The CHOMP finite-difference metric M and the matrices derived from it (paper, eq. 8-9).

M (T, T): first row and column zero (the start configuration is fixed), the rest the tridiagonal
[-1, 2, -1] second-difference operator. "M^-1" in the paper is its Moore-Penrose pseudo-inverse.
M^-1 [0, ..., 0, dq_T] spreads a goal change as a linear ramp from the fixed start; the STOMP
covariance (M^T M)^+ gives smooth whole-trajectory noise that leaves the start unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np


def chomp_metric(num_waypoints: int) -> np.ndarray:
    """M, (T, T)."""
    t = num_waypoints
    m = np.zeros((t, t))
    idx = np.arange(1, t)
    m[idx, idx] = 2.0
    m[idx[:-1], idx[:-1] + 1] = -1.0
    m[idx[:-1] + 1, idx[:-1]] = -1.0
    return m


@dataclass(frozen=True)
class Metric:
    """Precomputed matrices for T waypoints.

    m: (T, T) M;  m_pinv: (T, T) M^+;  stomp_cov: (T, T) (M^T M)^+ scaled so its largest entry is 1
    (STOMP's scaling: unscaled, its low-frequency entries are ~1e4 and samples move joints by tens of
    radians); stomp_factor: (T, T) F with F F^T = stomp_cov, for sampling.
    """

    m: np.ndarray
    m_pinv: np.ndarray
    stomp_cov: np.ndarray
    stomp_factor: np.ndarray

    @property
    def num_waypoints(self) -> int:
        return self.m.shape[0]

    def goal_ramp(self) -> np.ndarray:
        """M^+ e_T, (T,): how a unit change of the last waypoint spreads over the trajectory."""
        return self.m_pinv[:, -1]


@lru_cache(maxsize=8)
def metric(num_waypoints: int) -> Metric:
    m = chomp_metric(num_waypoints)
    m_pinv = np.linalg.pinv(m)
    cov = np.linalg.pinv(m.T @ m)
    cov = 0.5 * (cov + cov.T)
    cov /= np.abs(cov).max()
    w, v = np.linalg.eigh(cov)
    factor = v * np.sqrt(np.clip(w, 0.0, None))
    for a in (m, m_pinv, cov, factor):
        a.setflags(write=False)
    return Metric(m=m, m_pinv=m_pinv, stomp_cov=cov, stomp_factor=factor)


def smoothness_cost(positions: np.ndarray) -> np.ndarray:
    """Sum of squared second differences over time and joints. positions (..., T, D) -> (...)."""
    acc = positions[..., 2:, :] - 2 * positions[..., 1:-1, :] + positions[..., :-2, :]
    return np.sum(acc**2, axis=(-2, -1))

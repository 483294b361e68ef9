"""Augmentation as the paper's equations: fixed start, smooth perturbations, the stated covariance."""

import numpy as np
import pytest

from atp.augmentation import AugmentationConfig, augment, goal_perturbations, smooth_noise
from atp.demos import load_demonstrations
from atp.errors import InvalidArgumentError
from atp.metric import chomp_metric, metric

from conftest import PAPER_DEMOS

T, D = 50, 7
# Relative tolerance of an empirical covariance from N samples: a few times 1/sqrt(N).
N_COV = 40000
COV_REL_TOL = 0.06


def test_metric_is_the_papers_matrix():
    m = chomp_metric(5)
    expected = np.array([[0, 0, 0, 0, 0], [0, 2, -1, 0, 0], [0, -1, 2, -1, 0], [0, 0, -1, 2, -1], [0, 0, 0, -1, 2]])
    np.testing.assert_array_equal(m, expected)
    met = metric(T)
    assert met.stomp_cov.max() == pytest.approx(1.0)
    np.testing.assert_allclose(met.stomp_factor @ met.stomp_factor.T, met.stomp_cov, atol=1e-10)
    np.testing.assert_allclose(met.m_pinv, np.linalg.pinv(chomp_metric(T)), atol=1e-12)


def test_goal_perturbation_is_m_pinv_of_last_waypoint(rng):
    std = np.full(D, 0.1)
    dxi = goal_perturbations(np.random.default_rng(3), 8, T, std)
    dq = np.random.default_rng(3).standard_normal((8, D)) * std
    e = np.zeros((T, D))
    for b in range(8):
        e[:] = 0
        e[-1] = dq[b]
        np.testing.assert_allclose(dxi[b], metric(T).m_pinv @ e, atol=1e-12)


def test_goal_perturbation_covariance_matches_formula():
    std = np.array([0.15, 0.15, 0.1, 0.25, 0.1, 0.1, 0.1])
    dxi = goal_perturbations(np.random.default_rng(0), N_COV, T, std)
    ramp = metric(T).goal_ramp()
    for t in (10, 30, 49):
        emp = np.cov(dxi[:, t].T)
        np.testing.assert_allclose(np.diag(emp), (ramp[t] * std) ** 2, rtol=COV_REL_TOL)


def test_smooth_noise_covariance_matches_formula():
    a = 0.01
    eps = smooth_noise(np.random.default_rng(1), N_COV, T, D, a)
    emp = np.einsum("nt,ns->ts", eps[:, :, 2], eps[:, :, 2]) / N_COV
    expected = a * metric(T).stomp_cov
    assert np.abs(emp - expected).max() < COV_REL_TOL * expected.max()
    # Joints are independent.
    cross = np.einsum("nt,ns->ts", eps[:, :, 0], eps[:, :, 1]) / N_COV
    assert np.abs(cross).max() < COV_REL_TOL * expected.max()


def test_start_never_moves_and_samples_are_smooth(lwr4):
    demos = load_demonstrations(PAPER_DEMOS, lwr4).positions
    samples, goals, which = augment(lwr4, demos, AugmentationConfig(num_samples=500, seed=0))
    np.testing.assert_array_equal(samples[:, 0], demos[which, 0])
    pert = samples - demos[which]
    size = np.abs(pert).max(axis=1)                                     # (S, D)
    second = np.abs(np.diff(pert, 2, axis=1)).max(axis=1)               # (S, D)
    ratio = second / size
    # Smooth: second differences are a small fraction of the perturbation's size. White noise of the
    # same size gives a ratio above 1; the paper's covariance leaves the second differences white
    # with a small, fixed variance, so the ratio is largest for the smallest perturbations.
    white = np.random.default_rng(0).standard_normal((500, T, D))
    white_ratio = np.abs(np.diff(white, 2, axis=1)).max(axis=1) / np.abs(white).max(axis=1)
    assert np.median(ratio) < 0.06 and np.percentile(ratio, 99) < 0.25
    assert np.median(white_ratio) > 1.0
    assert np.all(lwr4.within_limits(samples))
    np.testing.assert_allclose(goals, lwr4.fk(samples[:, -1]), atol=1e-12)


def test_demos_chosen_uniformly_and_deterministic(lwr4):
    demos = load_demonstrations(PAPER_DEMOS, lwr4).positions
    s1, g1, w1 = augment(lwr4, demos, AugmentationConfig(num_samples=4000, seed=5))
    s2, g2, w2 = augment(lwr4, demos, AugmentationConfig(num_samples=4000, seed=5))
    np.testing.assert_array_equal(s1, s2)
    counts = np.bincount(w1, minlength=4) / 4000
    np.testing.assert_allclose(counts, 0.25, atol=0.03)


def test_bad_config_is_refused(lwr4):
    with pytest.raises(InvalidArgumentError, match="num_samples"):
        AugmentationConfig(num_samples=0)
    demos = load_demonstrations(PAPER_DEMOS, lwr4).positions
    with pytest.raises(InvalidArgumentError, match="demos"):
        augment(lwr4, demos[:, :, :6], AugmentationConfig(num_samples=10))

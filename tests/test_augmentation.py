"""Augmentation as the paper's equations: fixed start, smooth perturbations, the stated covariance."""

import numpy as np
import pytest

from atp.learn.augmentation import (AugmentationConfig, augment, goal_perturbations, goal_shifts, hand_path_perturbations,
                              pinned_smooth_noise, progress_profile, smooth_noise)
from atp.learn.demos import load_demonstrations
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


# --- the hand_path option (not in the paper) ------------------------------------------------------
def test_pinned_noise_covariance_matches_formula_and_pins_both_ends():
    a = 0.01
    eps = pinned_smooth_noise(np.random.default_rng(2), N_COV, T, D, a)
    assert eps.shape == (N_COV, T, D)
    assert np.all(eps[:, 0] == 0) and np.all(eps[:, -1] == 0)
    k = metric(T).stomp_cov
    expected = a * (k - np.outer(k[:, -1], k[-1]) / k[-1, -1])
    emp = np.einsum("nt,ns->ts", eps[:, :, 4], eps[:, :, 4]) / N_COV
    assert np.abs(emp - expected).max() < COV_REL_TOL * expected.max()
    cross = np.einsum("nt,ns->ts", eps[:, :, 0], eps[:, :, 3]) / N_COV
    assert np.abs(cross).max() < COV_REL_TOL * expected.max()


def _two_segment_path(t_count=T, split_s=2.0, total_s=3.0):
    """A teacher's hand path: straight min-jerk to a pre-grasp, stop, straight min-jerk in. (T, 3)."""
    from atp_sim.teach import minimum_jerk

    t = np.linspace(0, total_s, t_count)
    a, b, c = np.array([0.0, -0.3, 0.6]), np.array([0.05, -0.55, 0.35]), np.array([0.05, -0.7, 0.2])
    first = minimum_jerk(np.clip(t / split_s, 0, 1))
    second = minimum_jerk(np.clip((t - split_s) / (total_s - split_s), 0, 1))
    path = a + first[:, None] * (b - a) + second[:, None] * (c - b)
    return path, np.where(t < split_s, first, 1.0)


def test_progress_follows_the_demonstrations_own_phase():
    path, phase = _two_segment_path()
    s = progress_profile(path[None])[0]
    assert s.shape == (T,) and s[0] == 0.0
    assert np.all(np.diff(s) >= 0) and s.max() <= 1.0
    # the first segment's progress is its min-jerk phase (towards the waypoint nearest the stop);
    # from the stop on, the approach moves whole
    speed = np.linalg.norm(path[2:] - path[:-2], axis=1)          # at waypoints 1..T-2
    stop = 6 + int(np.argmin(speed[5:-5]))
    np.testing.assert_allclose(s[:stop], phase[:stop] / phase[stop], atol=1e-12)
    np.testing.assert_array_equal(s[stop:], 1.0)
    # one segment, no stop: the progress along it
    from atp_sim.teach import minimum_jerk

    line = minimum_jerk(np.linspace(0, 1, T))[:, None] * np.array([0.1, 0.2, -0.3])
    np.testing.assert_allclose(progress_profile(line[None])[0], minimum_jerk(np.linspace(0, 1, T)), atol=1e-12)


def test_progress_of_the_paper_demos_stops_before_the_approach(lwr4):
    demos = load_demonstrations(PAPER_DEMOS, lwr4).positions
    s = progress_profile(lwr4.fk(demos))
    # the teacher stops at the pre-grasp after 2 of 3 s: waypoint 32 of 50
    assert np.all(s[:, 33:] == 1.0) and np.all(s[:, 31] < 1.0)


def test_goal_shifts_have_the_linearised_covariance(lwr4):
    demos = load_demonstrations(PAPER_DEMOS, lwr4).positions
    std = np.full(D, 1e-3)
    q_goal = np.broadcast_to(demos[0, -1], (N_COV, D))
    dx = goal_shifts(lwr4, q_goal, np.random.default_rng(4).standard_normal((N_COV, D)) * std)
    jp = lwr4.jacobian(demos[0, -1])[:3]
    expected = jp @ np.diag(std**2) @ jp.T
    assert np.abs(np.cov(dx.T) - expected).max() < COV_REL_TOL * np.abs(expected).max()


def test_hand_path_moves_the_hand_by_its_progress_and_keeps_orientation(lwr4):
    demos = load_demonstrations(PAPER_DEMOS, lwr4).positions
    rng = np.random.default_rng(6)
    which = rng.integers(0, 4, 40)
    shifts = rng.normal(0.0, 0.05, (40, 3))
    dxi, ok = hand_path_perturbations(lwr4, demos, which, shifts)
    assert dxi.shape == (40, T, D) and ok.shape == (40,) and ok.mean() > 0.5
    assert np.all(dxi[:, 0] == 0.0)
    s = progress_profile(lwr4.fk(demos))[which]
    moved = lwr4.fk_pose(demos[which] + dxi)
    orig = lwr4.fk_pose(demos[which])
    np.testing.assert_allclose(moved[ok, :, :3, 3], orig[ok, :, :3, 3] + s[ok, :, None] * shifts[ok, None], atol=1e-4)
    np.testing.assert_allclose(moved[ok, :, :3, :3], orig[ok, :, :3, :3], atol=2e-3)
    # the goal moves by the whole shift
    np.testing.assert_allclose(moved[ok, -1, :3, 3] - orig[ok, -1, :3, 3], shifts[ok], atol=1e-4)


def test_hand_path_augmentation_start_fixed_goals_exact_and_limits(lwr4):
    demos = load_demonstrations(PAPER_DEMOS, lwr4).positions
    cfg = AugmentationConfig(num_samples=200, seed=1, goal_perturbation="hand_path")
    assert cfg.pinned_noise
    samples, goals, which = augment(lwr4, demos, cfg)
    assert samples.shape == (200, T, D) and goals.shape == (200, 3)
    np.testing.assert_array_equal(samples[:, 0], demos[which, 0])
    assert np.all(lwr4.within_limits(samples))
    np.testing.assert_allclose(goals, lwr4.fk(samples[:, -1]), atol=1e-12)
    # the noise is pinned at the goal: every sample's hand ends on the demonstration's goal pose
    # moved, the orientation kept
    end = lwr4.fk_pose(samples[:, -1])[:, :3, :3]
    np.testing.assert_allclose(end, lwr4.fk_pose(demos[which, -1])[:, :3, :3], atol=2e-3)
    again = augment(lwr4, demos, cfg)
    np.testing.assert_array_equal(samples, again[0])


def test_unknown_goal_perturbation_is_refused():
    with pytest.raises(InvalidArgumentError, match="goal_perturbation"):
        AugmentationConfig(goal_perturbation="warp")


def test_neighbour_fraction_shrinks_the_goal_spread_to_the_nearest_goal_of_the_kind(lwr4):
    """A demonstration and its copy 4 cm away, one kind: each one's samples spread their goals about
    half-way to the other (not the paper's ~10 cm); a demonstration alone in its kind keeps Sigma_g."""
    from atp.learn.augmentation import neighbour_goal_scales
    from atp.plan.projection import project

    demos = load_demonstrations(PAPER_DEMOS, lwr4).positions
    near = project(lwr4, demos[:1], (lwr4.fk(demos[0, -1]) + np.array([0.04, 0.0, 0.0]))[None])[0].positions
    several = np.stack([demos[0], near, demos[2]])
    kind = np.array([0, 0, 1])
    goal_std = np.asarray(AugmentationConfig().goal_std_rad)
    scales = neighbour_goal_scales(lwr4, several, kind, goal_std, fraction=0.5)
    assert scales[2] == 1.0 and np.all(scales[:2] < 1.0)
    cfg = AugmentationConfig(num_samples=3000, seed=2, neighbour_fraction=0.5)
    _, goals, which = augment(lwr4, several, cfg, kind=kind)
    _, paper_goals, paper_which = augment(lwr4, several, AugmentationConfig(num_samples=3000, seed=2))
    for i, centre in enumerate(lwr4.fk(several[:, -1])):
        spread = np.sqrt(np.mean(np.sum((goals[which == i] - centre) ** 2, axis=1)))
        paper = np.sqrt(np.mean(np.sum((paper_goals[paper_which == i] - centre) ** 2, axis=1)))
        if i < 2:
            assert 0.01 <= spread <= 0.03 < paper      # about half of the 4 cm (m), rms over samples
        else:
            assert spread == pytest.approx(paper, rel=0.1)


def test_neighbour_fraction_out_of_range_is_refused():
    with pytest.raises(InvalidArgumentError, match="neighbour_fraction") as e:
        AugmentationConfig(neighbour_fraction=0.0)
    assert e.value.field == "neighbour_fraction"


def one_kind_at_three_goals(lwr4):
    """The paper's first bottle grasp projected onto its goal and 4 and 8 cm along x (kind 0), and a bag
    grasp (kind 1) -> (demos (4, T, D) rad, kind (4,), the first goal (3,) m)."""
    from atp.plan.projection import project

    demos = load_demonstrations(PAPER_DEMOS, lwr4).positions
    start = lwr4.fk(demos[0, -1])
    copies = [project(lwr4, demos[:1], (start + np.array([dx, 0.0, 0.0]))[None])[0].positions
              for dx in (0.0, 0.04, 0.08)]
    return np.stack([*copies, demos[2]]), np.array([0, 0, 0, 1]), start


def test_kind_blend_samples_lie_between_a_kinds_demonstrations(lwr4):
    """Three copies of a bottle grasp at goals 4 cm apart (one kind) and a bag grasp (another): each
    sample's base is a convex combination of its demonstration and its two nearest of its kind, so without
    noise or goal spread the samples start at home and end between their kind's goals; the bag grasp,
    alone in its kind, is reproduced as it is."""
    from atp.learn.augmentation import blended_bases, kind_neighbours

    several, kind, start = one_kind_at_three_goals(lwr4)
    near = kind_neighbours(lwr4, several, kind, 2)
    assert near[0].tolist() == [1, 2] and sorted(near[1].tolist()) == [0, 2] and near[3].tolist() == []
    rng = np.random.default_rng(0)
    which = np.array([0] * 50 + [3] * 5)
    bases = blended_bases(rng, several, which, near)
    np.testing.assert_array_equal(bases[:, 0], np.broadcast_to(several[0, 0], bases[:, 0].shape))
    np.testing.assert_array_equal(bases[50:], several[[3] * 5])
    x_end = lwr4.fk(bases[:50, -1])[:, 0] - start[0]
    assert x_end.min() > -0.005 and x_end.max() < 0.085 and x_end.std() > 0.01     # between 0 and 8 cm
    cfg = AugmentationConfig(num_samples=200, seed=4, kind_blend=2, goal_std_rad=0.0, stomp_variance_rad2=0.0)
    samples, _, which = augment(lwr4, several, cfg, kind=kind)
    assert np.all(lwr4.within_limits(samples))
    np.testing.assert_allclose(samples[which == 3], several[[3] * int(np.sum(which == 3))], atol=1e-12)


def test_goal_weighted_blend_makes_one_motion_per_goal(lwr4):
    """kind_blend_weights="goal" on three copies of a bottle grasp 4 cm apart (one kind) and a bag grasp:
    without smooth noise every sample ends at its goal within the IK's tolerance and starts at home; two
    samples whose goals are within 5 mm of each other are the same motion to 0.01 rad (the weights follow
    the goal), where Dirichlet weights give different motions at one goal."""
    from atp.learn.augmentation import HAND_PATH_POSITION_TOL_M, goal_blends, kind_neighbours

    several, kind, start = one_kind_at_three_goals(lwr4)
    goals = start + np.array([[0.02, 0.0, 0.0], [0.0, 0.0, 0.0]])
    moved, reached = goal_blends(lwr4, several, np.array([0, 1]), kind_neighbours(lwr4, several, kind, 2), goals)
    assert reached.all()
    np.testing.assert_allclose(lwr4.fk(moved[:, -1]), goals, atol=HAND_PATH_POSITION_TOL_M)
    # at demonstration 0's own goal the blend is (to 1e-3 rad) demonstration 0, even drawn around demo 1
    assert np.abs(moved[1] - several[0]).max() < 1e-3

    def spread_at_one_goal(weights):
        cfg = AugmentationConfig(num_samples=400, seed=5, kind_blend=2, kind_blend_weights=weights,
                                 neighbour_fraction=1.0, stomp_variance_rad2=0.0)
        samples, sample_goals, which = augment(lwr4, several, cfg, kind=kind)
        mine = np.flatnonzero(which < 3)
        d_goal = np.linalg.norm(sample_goals[mine, None] - sample_goals[None, mine], axis=-1)
        a, b = np.nonzero(np.triu(d_goal < 0.005, k=1))
        rms = np.sqrt(np.mean((samples[mine[a]] - samples[mine[b]]) ** 2, axis=(1, 2)))
        return samples, which, len(a), float(np.percentile(rms, 90))

    samples, which, close_pairs, by_goal = spread_at_one_goal("goal")
    _, _, _, by_dirichlet = spread_at_one_goal("dirichlet")
    assert close_pairs > 20
    assert by_goal < 0.01 < by_dirichlet
    np.testing.assert_array_equal(samples[:, 0], several[which, 0])


def test_kinds_at_one_goal_are_augmented_as_the_paper_does(lwr4):
    """The paper's four demonstrations (two kinds, each at one goal): the augmentation `--motion-types auto`
    sets (kinds_augmentation) gives the paper's samples bit for bit."""
    from atp.learn.augmentation import kinds_augmentation

    demos = load_demonstrations(PAPER_DEMOS, lwr4).positions
    kind = np.array([0, 0, 1, 1])
    paper = augment(lwr4, demos, AugmentationConfig(num_samples=300, seed=7))
    auto = augment(lwr4, demos, AugmentationConfig(num_samples=300, seed=7, **kinds_augmentation()), kind=kind)
    for a, b in zip(paper, auto):
        np.testing.assert_array_equal(a, b)


def test_kind_blend_refuses_what_it_cannot_do():
    for bad, match in [(dict(kind_blend=0), "kind_blend"), (dict(kind_blend=1.5), "kind_blend"),
                       (dict(kind_blend_weights="idw"), "kind_blend_weights"),
                       (dict(kind_blend=2, goal_perturbation="hand_path"), "ramp goal perturbation")]:
        with pytest.raises(InvalidArgumentError, match=match):
            AugmentationConfig(**bad)

"""FID, diversity, multimodality and the confidence intervals on cases with known answers."""

import numpy as np
import pytest

from scenic_usd.eval.stats import bootstrap_ci, diversity, fid, mean_ci, multimodality


def test_fid_is_zero_for_one_set_and_the_squared_shift_for_shifted_copies():
    x = np.random.default_rng(0).normal(size=(500, 4))
    assert fid(x, x) == pytest.approx(0.0, abs=1e-6)
    shift = np.array([3.0, 0.0, -4.0, 0.0])
    assert fid(x, x + shift) == pytest.approx(25.0, rel=1e-6)  # same covariance: only ||mu||^2


def test_fid_with_fewer_samples_than_dimensions_is_finite_and_quiet(recwarn):
    x = np.random.default_rng(2).normal(size=(5, 16))
    assert np.isfinite(fid(x, x + 1.0)) and fid(x, x + 1.0) == pytest.approx(16.0, rel=1e-3)
    assert not [w for w in recwarn if "singular" in str(w.message).lower()]


def test_fid_of_scaled_gaussians_matches_the_closed_form():
    x = np.random.default_rng(1).normal(size=(4000, 3))
    # N(0, I) against N(0, 4 I): tr(I + 4I - 2*2I) = 3 (estimated from samples)
    assert fid(x, 2.0 * x) == pytest.approx(3.0 * np.var(x, ddof=1), rel=0.05)


def test_diversity_of_two_points_is_their_distance_and_never_pairs_a_motion_with_itself():
    f = np.array([[0.0, 0.0], [3.0, 4.0]])
    assert diversity(f, pairs=50) == pytest.approx(5.0)
    assert np.isnan(diversity(f[:1]))


def test_multimodality_is_the_mean_distance_within_a_condition():
    f = np.zeros((2, 3, 1))
    f[0, :, 0] = [0.0, 1.0, 2.0]  # pairs: 1, 2, 1 -> 4/3
    f[1, :, 0] = [5.0, 5.0, 5.0]  # identical samples: 0
    assert multimodality(f) == pytest.approx((4 / 3 + 0) / 2)
    assert np.isnan(multimodality(f[:, :1]))


def test_mean_ci_uses_the_student_t_quantile():
    mean, half = mean_ci([1.0, 2.0, 3.0])
    assert mean == pytest.approx(2.0)
    assert half == pytest.approx(4.302653 * 1.0 / np.sqrt(3), rel=1e-5)
    assert mean_ci([4.0]) == (4.0, 0.0)
    assert mean_ci([float("nan"), 2.0, 2.0]) == (2.0, 0.0)


def test_bootstrap_ci_narrows_with_more_items():
    rng = np.random.default_rng(0)
    _, wide = bootstrap_ci(rng.normal(size=20))
    _, narrow = bootstrap_ci(rng.normal(size=2000))
    assert narrow < wide / 5

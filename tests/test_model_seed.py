"""The rollout's first seed: the medoid standing window, from redistributable sources only."""

import numpy as np

from scenic_usd.model.seed import arms_down_seed, standing_seed

K, N = 10, 40


def _windows(n=30, seed=0):
    rng = np.random.default_rng(seed)
    pos = np.zeros((n, N, 3), np.float32)
    pos[..., 2] = 0.9
    rot = np.zeros((n, N, 22, 6), np.float32)
    rot[..., 0], rot[..., 4] = 1.0, 1.0
    rot[:, :, 1:] += 0.05 * rng.standard_normal((n, 1, 21, 6)).astype(np.float32)  # a pose per window
    labels = np.zeros((n, N), np.int64)  # all "stand" (class 0)
    return pos, rot, labels


def _ground(idx):
    return np.zeros(len(idx))


def test_the_seed_is_the_medoid_of_the_allowed_stand_windows():
    pos, rot, labels = _windows()
    rot[7, :, 1:] = rot[:, :, 1:].mean(0)  # window 7 sits at the centre of all poses
    p, r = standing_seed(pos, rot, _ground, labels, 0, K)
    assert p.shape == (K, 3) and r.shape == (K, 22, 6)
    assert np.allclose(r[:, 1:], rot[7, :K, 1:]) and np.allclose(p[:, 2], 0.9)
    allowed = np.ones(len(pos), bool)
    allowed[7] = False  # e.g. a SAMP window: its frames may not ship
    _, r2 = standing_seed(pos, rot, _ground, labels, 0, K, allowed=allowed)
    assert not np.allclose(r2[:, 1:], rot[7, :K, 1:])
    assert any(np.allclose(r2[:, 1:], rot[i, :K, 1:]) for i in np.flatnonzero(allowed))


def test_without_stand_windows_the_stillest_allowed_ones_serve():
    pos, rot, labels = _windows()
    labels[:] = 1  # no stand label anywhere
    pos[:, :, 0] = np.linspace(0, 1, N)[None] * np.arange(len(pos))[:, None]  # window i walks i metres
    allowed = np.ones(len(pos), bool)
    allowed[:5] = False  # the stillest windows are not allowed
    p, _ = standing_seed(pos, rot, _ground, labels, 0, K, allowed=allowed)
    travel = np.linalg.norm(np.diff(p, axis=0), axis=-1).sum()
    assert 0 < travel < 12 * 10 / (N - 1)  # among the stillest of the allowed (5..12 m windows)


def test_the_fallback_has_the_arms_down():
    pos, rot = arms_down_seed(K, 0.93)
    assert np.allclose(pos[:, 2], 0.93)
    assert not np.allclose(rot[:, 16], [1, 0, 0, 0, 1, 0])  # shoulders turned from the T-pose

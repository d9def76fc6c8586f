"""Distribution metrics on recogniser features and the confidence intervals of the table.

FID, diversity and multimodality follow Guo et al. 2022 (HumanML3D), the protocol SCENIC's
Table 1 uses: FID is the Fréchet distance between Gaussians fitted to two feature sets;
diversity the mean distance between random pairs of generated motions; multimodality the mean
distance between pairs of motions generated for the *same* condition.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
from scipy import linalg
from scipy.stats import t as student_t


def fid(a: np.ndarray, b: np.ndarray) -> float:
    """Fréchet distance ||mu_a - mu_b||^2 + tr(S_a + S_b - 2 (S_a S_b)^1/2) of (N, D) features."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    mu = a.mean(0) - b.mean(0)
    sa, sb = np.cov(a, rowvar=False), np.cov(b, rowvar=False)
    with warnings.catch_warnings():
        warnings.simplefilter("error", linalg.LinAlgWarning)
        try:
            covmean = linalg.sqrtm(sa @ sb)
        except linalg.LinAlgWarning:
            covmean = None
    if covmean is None or not np.isfinite(covmean).all():
        # singular product (fewer samples than dimensions): regularise, as pytorch-fid does
        eps = np.eye(len(sa)) * 1e-6 * max(np.trace(sa), np.trace(sb), 1e-12) / len(sa)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", linalg.LinAlgWarning)
            covmean = linalg.sqrtm((sa + eps) @ (sb + eps))
    covmean = np.real(covmean)
    return float(mu @ mu + np.trace(sa) + np.trace(sb) - 2.0 * np.trace(covmean))


def diversity(features: np.ndarray, pairs: int = 300, seed: int = 0) -> float:
    """Mean L2 distance between ``pairs`` random pairs of distinct motions."""
    f = np.asarray(features, np.float64)
    if len(f) < 2:
        return float("nan")
    rng = np.random.default_rng(seed)
    i = rng.integers(0, len(f), pairs)
    j = (i + rng.integers(1, len(f), pairs)) % len(f)  # never the same motion twice
    return float(np.linalg.norm(f[i] - f[j], axis=1).mean())


def multimodality(features: np.ndarray) -> float:
    """(C, R, D): R motions per condition -> mean distance over all pairs within a condition."""
    f = np.asarray(features, np.float64)
    if f.ndim != 3 or f.shape[1] < 2:
        return float("nan")
    d = np.linalg.norm(f[:, :, None] - f[:, None, :], axis=-1)
    iu = np.triu_indices(f.shape[1], 1)
    return float(d[:, iu[0], iu[1]].mean())


def mean_ci(values, level: float = 0.95) -> tuple[float, float]:
    """Mean and the half-width of its Student-t confidence interval over repeated runs.

    With few repeats (3 by default) the t quantile (4.30 for 3) is the honest one; the 1.96 of
    a normal would understate the interval. One value (or identical values) gives a width of 0.
    """
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], np.float64)
    if len(v) == 0:
        return float("nan"), float("nan")
    if len(v) == 1:
        return float(v[0]), 0.0
    q = float(student_t.ppf(0.5 + level / 2.0, len(v) - 1))
    return float(v.mean()), float(q * v.std(ddof=1) / math.sqrt(len(v)))


def bootstrap_ci(per_item: np.ndarray, level: float = 0.95, n: int = 1000, seed: int = 0) -> tuple[float, float]:
    """Mean of per-item values and the half-width of a percentile bootstrap interval over items
    (for metrics that need all repeats at once, such as multimodality)."""
    v = np.asarray(per_item, np.float64)
    v = v[np.isfinite(v)]
    if len(v) == 0:
        return float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    means = v[rng.integers(0, len(v), (n, len(v)))].mean(1)
    lo, hi = np.quantile(means, [0.5 - level / 2.0, 0.5 + level / 2.0])
    return float(v.mean()), float((hi - lo) / 2.0)

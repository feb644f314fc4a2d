"""DTW kernel: equal to dtaidistance's distance_fast (within 1e-6) on identical inputs in both of its cost
conventions, and the paper's two-arm cost equal to a plain-Python dynamic programme."""

from __future__ import annotations

import numpy as np
import pytest
from dtaidistance import dtw_ndim

from models.retriever.dtw import dtw, dtw_pairs, dtw_to_many


def _python_dtw(a, b):
    """Reference: D[i, j] = δ(a_i, b_j) + min(D[i-1, j-1], D[i-1, j], D[i, j-1]), δ = mean over arms of ‖·‖."""
    n, m = len(a), len(b)
    d = np.full((n + 1, m + 1), np.inf)
    d[0, 0] = 0.0
    for i in range(n):
        for j in range(m):
            delta = np.mean(np.linalg.norm(a[i] - b[j], axis=-1))
            d[i + 1, j + 1] = delta + min(d[i, j], d[i, j + 1], d[i + 1, j])
    return d[n, m]


@pytest.mark.parametrize("seed", range(6))
def test_equals_dtaidistance_on_random_cases(seed):
    rng = np.random.default_rng(seed)
    k1, k2 = rng.integers(2, 30, size=2)
    a, b = rng.random((k1, 2, 3)), rng.random((k2, 2, 3))
    # default convention: squared Euclidean of the 6-D points accumulated, square root at the end
    ref = dtw_ndim.distance_fast(a.reshape(k1, 6), b.reshape(k2, 6))
    assert abs(dtw(a, b, "sqeuclidean") - ref) < 1e-6
    # inner_dist="euclidean": plain Euclidean accumulated; for one arm this is exactly the paper's δ
    a1, b1 = a[:, :1], b[:, :1]
    ref1 = dtw_ndim.distance_fast(a1.reshape(k1, 3), b1.reshape(k2, 3), inner_dist="euclidean")
    assert abs(dtw(a1, b1, "euclidean") - ref1) < 1e-6
    assert abs(dtw(a1, b1, "paper") - ref1) < 1e-6
    # the paper's two-arm δ (mean of the two arms' distances) against a plain dynamic programme
    assert abs(dtw(a, b, "paper") - _python_dtw(a, b)) < 1e-9


def test_batched_paths_agree_and_basic_properties():
    rng = np.random.default_rng(7)
    x = rng.random((5, 8, 2, 3))
    y = rng.random((9, 8, 2, 3))
    ia, ib = rng.integers(0, 5, 40), rng.integers(0, 9, 40)
    batched = dtw_pairs(x, y, ia, ib)
    single = np.array([dtw(x[i], y[j]) for i, j in zip(ia, ib)])
    np.testing.assert_allclose(batched, single, rtol=0, atol=1e-12)
    np.testing.assert_allclose(dtw_to_many(x[0], y), [dtw(x[0], v) for v in y], atol=1e-12)
    assert dtw(x[0], x[0]) == 0.0
    assert abs(dtw(x[0], x[1]) - dtw(x[1], x[0])) < 1e-12
    # a time-shifted copy warps onto the original more cheaply than onto a different trajectory
    t = np.linspace(0, 1, 12)
    path = np.stack([np.stack([t, t ** 2, 0 * t], 1)] * 2, 1)
    shifted = np.concatenate([path[:1], path[:-1]])
    assert dtw(path, shifted) < dtw(path, path[::-1])


def test_bad_inputs_raise():
    with pytest.raises(ValueError, match="metric"):
        dtw(np.zeros((3, 2, 3)), np.zeros((3, 2, 3)), "cosine")
    with pytest.raises(ValueError, match="same arms"):
        dtw_pairs(np.zeros((1, 3, 2, 3)), np.zeros((1, 3, 1, 3)), [0], [0])
    with pytest.raises(IndexError):
        dtw_pairs(np.zeros((1, 3, 2, 3)), np.zeros((1, 3, 2, 3)), [0], [1])

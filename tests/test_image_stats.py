"""Image statistics from per-channel histograms give exactly what sorting the sampled pixels gives."""

from __future__ import annotations

import numpy as np
import pytest

from backend.library.lerobot.stats import MAX_STATS_FRAMES, feature_stats, image_stats


@pytest.mark.parametrize("shape", [(250, 12, 16, 3), (7, 5, 3, 3), (1, 1, 1, 3)])
def test_histogram_stats_equal_sorted_stats(shape):
    rng = np.random.default_rng(shape[0])
    frames = rng.integers(0, 256, shape, dtype=np.uint8)
    frames[..., 1] //= 7  # a skewed channel
    frames[..., 2] = 200  # a constant one
    got = image_stats(frames)
    idx = np.linspace(0, len(frames) - 1, min(len(frames), MAX_STATS_FRAMES)).round().astype(int)
    want = feature_stats(frames[idx].reshape(-1, 3).astype(np.float64) / 255.0)
    assert got["count"].tolist() == [len(idx)]
    for k, v in want.items():
        if k != "count":
            assert got[k].shape == (3, 1, 1)
            np.testing.assert_allclose(got[k].ravel(), v, rtol=0, atol=1e-12, err_msg=k)

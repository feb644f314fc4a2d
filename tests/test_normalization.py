"""models/normalization: one min–max ``Bounds`` behind the action/proprio statistics and the gripper workspace box —
fit over episodes, normalise with clipping, round-trip, JSON files in the formats the library ships."""

from __future__ import annotations

import json

import numpy as np
import pytest

from models.normalization import Bounds, NormStats, WorkspaceBounds


def test_bounds_fit_normalize_and_round_trip():
    rng = np.random.default_rng(0)
    eps = [rng.uniform(-2.0, 3.0, (40, 4)), rng.uniform(-1.0, 1.0, (25, 4))]
    b = Bounds.fit(eps)
    flat = np.concatenate(eps)
    np.testing.assert_array_equal(b.low, flat.min(0))
    np.testing.assert_array_equal(b.high, flat.max(0))
    u = b.normalize(flat)
    assert u.min() == 0.0 and u.max() == 1.0
    np.testing.assert_allclose(b.denormalize(u), flat, atol=1e-12)
    assert np.all(b.normalize(b.high + 5.0) == 1.0) and np.all(b.normalize(b.low - 5.0) == 0.0)  # clipped
    const = Bounds.fit([np.ones((5, 2))])
    assert np.all(const.normalize(np.ones(2)) == 0.0)  # a constant dimension maps to 0, not NaN
    assert Bounds.fit([np.zeros((3, 2))], margin=0.5).low.tolist() == [-0.5, -0.5]


def test_bad_bounds_are_rejected():
    with pytest.raises(ValueError, match="below"):
        Bounds([0.0, 1.0], [1.0, 0.5])
    with pytest.raises(ValueError, match="shape"):
        Bounds([0.0, 1.0], [1.0])
    with pytest.raises(ValueError, match="non-finite"):
        Bounds.fit([np.array([[0.0], [np.nan]])])
    with pytest.raises(ValueError, match="no arrays"):
        Bounds.fit([])
    with pytest.raises(ValueError, match="3 axes"):
        WorkspaceBounds([0.0, 0.0], [1.0, 1.0])


def test_statistics_files_keep_their_format(tmp_path):
    stats = NormStats.fit([np.arange(28.0).reshape(2, 14)], [np.ones((3, 14))], meta={"episodes": 1})
    stats.save(tmp_path / "norm_stats.json")
    d = json.loads((tmp_path / "norm_stats.json").read_text())
    assert set(d) == {"action", "proprio", "meta"} and set(d["action"]) == {"low", "high"}
    back = NormStats.load(tmp_path / "norm_stats.json")
    np.testing.assert_array_equal(back.action.high, stats.action.high)
    assert back.meta == {"episodes": 1}
    box = WorkspaceBounds.fit([np.zeros((4, 2, 3)), np.ones((4, 2, 3))], margin=0.0, meta={"partition": "x"})
    box.save(tmp_path / "workspace.json")
    assert set(json.loads((tmp_path / "workspace.json").read_text())) == {"low", "high", "meta"}
    assert WorkspaceBounds.load(tmp_path / "workspace.json").normalize([0.5, 0.5, 0.5]).dtype == np.float32


def test_the_shipped_defaults_load():
    from backend.library.build import DEFAULTS_DIR

    assert NormStats.load(DEFAULTS_DIR / "norm_stats.json").action.dims == 14
    assert WorkspaceBounds.load(DEFAULTS_DIR / "workspace.json").dims == 3

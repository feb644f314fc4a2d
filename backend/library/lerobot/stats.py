"""Per-feature statistics as LeRobot stores them in meta/stats.json and the per-episode ``stats/...`` columns:
min/max/mean/std/count and quantiles q01..q99 (images per channel, in [0, 1])."""

from __future__ import annotations

import numpy as np

QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)  # LeRobot's DEFAULT_QUANTILES → stats keys q01 .. q99
MAX_STATS_FRAMES = 100  # image stats from at most this many frames per episode, evenly spaced (LeRobot samples too)


def feature_stats(values: np.ndarray) -> dict[str, np.ndarray]:
    """Stats over axis 0 of (T, D) or (T,) values, as LeRobot stores them (a (T,) feature gives shape (1,))."""
    v = np.asarray(values, dtype=np.float64)
    v = v.reshape(len(v), -1)
    out = {"min": v.min(0), "max": v.max(0), "mean": v.mean(0), "std": v.std(0), "count": np.array([len(v)])}
    for q, val in zip(QUANTILES, np.quantile(v, QUANTILES, axis=0)):
        out[f"q{round(q * 100):02d}"] = val
    return out


def image_stats(frames: np.ndarray) -> dict[str, np.ndarray]:
    """Per-channel stats of (T, H, W, 3) uint8 frames in [0, 1], shape (3, 1, 1) like LeRobot's."""
    idx = np.linspace(0, len(frames) - 1, min(len(frames), MAX_STATS_FRAMES)).round().astype(int)
    px = frames[idx].reshape(-1, 3).astype(np.float64) / 255.0
    s = feature_stats(px)
    return {k: v if k == "count" else v.reshape(3, 1, 1) for k, v in s.items()} | {"count": np.array([len(idx)])}


def aggregate_stats(per_episode: list[dict[str, dict[str, np.ndarray]]]) -> dict[str, dict[str, np.ndarray]]:
    """Combine per-episode stats as LeRobot's ``aggregate_stats`` does: exact min/max/mean/std (parallel variance),
    count-weighted quantiles."""
    out = {}
    for key in per_episode[0]:
        st = [e[key] for e in per_episode]
        means = np.stack([s["mean"] for s in st])
        w = np.array([float(s["count"][0]) for s in st]).reshape((len(st),) + (1,) * (means.ndim - 1))
        total = w.sum(0)
        mean = (means * w).sum(0) / total
        var = ((np.stack([s["std"] for s in st]) ** 2 + (means - mean) ** 2) * w).sum(0) / total
        agg = {"min": np.min([s["min"] for s in st], 0), "max": np.max([s["max"] for s in st], 0), "mean": mean,
               "std": np.sqrt(var), "count": np.array([int(w.sum())])}
        for q in [k for k in st[0] if k.startswith("q") and k[1:].isdigit()]:
            agg[q] = (np.stack([s[q] for s in st]) * w).sum(0) / total
        out[key] = agg
    return out


__all__ = ["MAX_STATS_FRAMES", "QUANTILES", "aggregate_stats", "feature_stats", "image_stats"]

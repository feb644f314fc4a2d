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
    """Per-channel stats of (T, H, W, 3) uint8 frames in [0, 1], shape (3, 1, 1) like LeRobot's.

    The same numbers as ``feature_stats`` over the sampled pixels / 255 (quantiles with numpy's linear
    interpolation), computed from each channel's 256-bin histogram instead of sorting ~2 M floats: ~20x faster.
    """
    frames = np.asarray(frames)
    idx = np.linspace(0, len(frames) - 1, min(len(frames), MAX_STATS_FRAMES)).round().astype(int)
    if frames.dtype != np.uint8:
        px = frames[idx].reshape(-1, 3).astype(np.float64) / 255.0
        s = feature_stats(px)
        return {k: v if k == "count" else v.reshape(3, 1, 1) for k, v in s.items()} | {"count": np.array([len(idx)])}
    px = frames[idx].reshape(-1, 3)
    values = np.arange(256, dtype=np.float64) / 255.0
    out: dict[str, list] = {}
    for c in range(3):
        hist = np.bincount(px[:, c], minlength=256).astype(np.float64)
        n = hist.sum()
        mean = (hist * values).sum() / n
        cum = np.cumsum(hist)
        nz = np.flatnonzero(hist)
        st = {"min": values[nz[0]], "max": values[nz[-1]], "mean": mean,
              "std": np.sqrt((hist * (values - mean) ** 2).sum() / n)}
        for q in QUANTILES:
            pos = (n - 1) * q  # numpy's "linear" method: between sorted[floor(pos)] and sorted[floor(pos) + 1]
            lo = int(np.floor(pos))
            a = values[np.searchsorted(cum, lo, side="right")]
            b = values[np.searchsorted(cum, min(lo + 1, n - 1), side="right")]
            st[f"q{round(q * 100):02d}"] = a + (pos - lo) * (b - a)
        for k, v in st.items():
            out.setdefault(k, []).append(v)
    return {k: np.asarray(v, np.float64).reshape(3, 1, 1) for k, v in out.items()} | {"count": np.array([len(idx)])}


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

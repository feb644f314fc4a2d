"""A chunk of k labels at the chunk rate → the 50 Hz actions the robot executes.

    actions50 = expand_chunk(chunk, rate=5, mode="interpolate")     # (k * 5, 14)

A label i of a chunk that starts at frame s is the 50 Hz action recorded at frame s + r*i (``TextActionCodec.chunk``,
``MicroDemoBuilder.window``), so step r*i of the chunk executes label i exactly. Between labels, "interpolate" moves
linearly to the next label (what the expert's smoothly moving targets did), "hold" keeps the label; after the last
label there is no next one, and both hold it for its r steps.
"""

from __future__ import annotations

import numpy as np

from backend.runtime.rollout.config import EXECUTION_MODES


def expand_chunk(chunk: np.ndarray, rate: int, mode: str = "interpolate") -> np.ndarray:
    """(k, D) labels, one every ``rate`` control steps → (k * rate, D) per-step actions."""
    chunk = np.asarray(chunk, np.float64)
    if chunk.ndim != 2 or len(chunk) < 1:
        raise ValueError(f"chunk must be (k, D) with k >= 1, got shape {chunk.shape}")
    if rate < 1:
        raise ValueError(f"rate must be >= 1, got {rate}")
    if mode not in EXECUTION_MODES:
        raise ValueError(f"mode must be one of {EXECUTION_MODES}, got {mode!r}")
    k = len(chunk)
    idx = np.arange(k * rate)
    i, j = idx // rate, idx % rate
    if mode == "hold":
        return chunk[i]
    nxt = chunk[np.minimum(i + 1, k - 1)]
    f = (j / rate)[:, None]
    f[i == k - 1] = 0.0  # the last label is held
    return chunk[i] + f * (nxt - chunk[i])


__all__ = ["expand_chunk"]

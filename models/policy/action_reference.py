"""What a policy's chunk is written relative to: nothing (its action frame alone) or its nearest retrieved demo.

    cfg.action_reference = "demo"
    stats = fit_residual_bounds(stats, residuals)           # residuals (N, k, 14): query chunk - nearest demo's chunk
    box = residual_bounds(stats)                            # a Bounds
    levels = residual_levels(chunk - ref, box, bins)        # (k, 14) ints in 0..bins-1: what the model writes
    chunk = ref + residual_values(levels, box, bins)        # what the runtime executes

With ``"demo"`` and at least one demo in the prompt, the query's chunk is written as its difference from the
*last* demo's chunk (the nearest: ``RetrieverContext`` and the training contexts put it right before the query),
in absolute joint targets, grippers included; a prompt without demos writes the chunk in the policy's
``action_frame`` as before. The model still writes numbers as text with its ordinary head; only what the numbers
mean changes.

Why (results/rerank/, results/library_size/): replaying the nearest library window's chunk as recorded, with no
learning, solved 43/50 SingleArmGrasp rollouts from a 600-episode library, while the policies that write the
chunk from scratch beside the same demos reached 12-25/50: they do not carry the demo's numbers over precisely.
Written as a correction to the nearest demo, a zero residual *is* that replay, and the model's job shrinks to
what differs between the demo's scene and the query's. Bins span the residuals' 0.5th-99.5th percentiles over
the training windows (``fit_residual_bounds``): their tails come from far neighbours, and 256 levels over the
full range would be coarser than the corrections that matter; a larger residual is clipped to the bounds.
"""

from __future__ import annotations

import numpy as np

from models.normalization import Bounds, NormStats

ACTION_REFERENCES = ("none", "demo")
META_KEY = "residual_bounds"


def check_reference(reference: str) -> str:
    if reference not in ACTION_REFERENCES:
        raise ValueError(f"action_reference must be one of {ACTION_REFERENCES}, got {reference!r}")
    return reference


def fit_residual_bounds(stats: NormStats, residuals, percentile: float = 0.5, margin: float = 0.05) -> NormStats:
    """``stats`` with ``meta["residual_bounds"]``: per action dimension the [percentile, 100 - percentile] range of
    ``residuals`` (N, k, dims) (query chunk minus its nearest demo's chunk, absolute), widened by ``margin`` × the
    width (at least 1e-4 wide)."""
    r = np.asarray(residuals, np.float64)
    r = r.reshape(-1, r.shape[-1])
    r = r[np.all(np.isfinite(r), axis=1)]
    if not len(r):
        raise ValueError("fit_residual_bounds needs at least one finite residual")
    if r.shape[1] != stats.action.dims:
        raise ValueError(f"residuals have {r.shape[1]} dims, the actions {stats.action.dims}")
    lo, hi = np.percentile(r, percentile, axis=0), np.percentile(r, 100.0 - percentile, axis=0)
    pad = margin * np.maximum(hi - lo, 1e-4)
    return NormStats(stats.action, stats.proprio, dict(stats.meta) | {
        META_KEY: Bounds(lo - pad, hi + pad).to_json() | {"n_residual_rows": int(len(r))}})


def residual_bounds(stats: NormStats) -> Bounds:
    """The (dims,) box the residual levels span; a policy with ``action_reference="demo"`` keeps it in its
    statistics."""
    b = (stats.meta or {}).get(META_KEY)
    if not b:
        raise ValueError('a policy with action_reference="demo" needs residual_bounds in its statistics '
                         "(fit_residual_bounds)")
    return Bounds.from_json(b)


def residual_levels(residual, bounds: Bounds, bins: int) -> np.ndarray:
    """(k, dims) residuals → int levels in 0..bins-1 (clipped to the bounds), as the codec bins its actions."""
    return np.rint(bounds.normalize(residual) * (bins - 1)).astype(np.int64)


def residual_values(levels, bounds: Bounds, bins: int) -> np.ndarray:
    """Inverse of ``residual_levels`` (to within half a level): (k, dims) levels → residuals."""
    return bounds.denormalize(np.asarray(levels, np.float64) / (bins - 1))


__all__ = ["ACTION_REFERENCES", "check_reference", "fit_residual_bounds", "residual_bounds", "residual_levels",
           "residual_values"]

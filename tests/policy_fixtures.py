"""Shared helpers of the policy tests: window caches cut from real (cached) expert episodes."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from library_fixtures import builder, cached_episode, fitted_stats
from models.policy.configuration_policy import PolicyConfig
from models.policy.data import WindowCache, with_last_actions


def episodes(cache_dir: Path, seeds=(0, 1)):
    return [cached_episode(cache_dir, s) for s in seeds]


def window_caches(cache_dir: Path, cfg: PolicyConfig | None = None, seeds=(0, 1)):
    """(caches per episode, stats): one WindowCache per recorded SingleArmGrasp episode."""
    cfg = cfg or PolicyConfig.baby()
    eps = episodes(cache_dir, seeds)
    b = builder(eps)
    stats, _ = fitted_stats(eps)
    meta = {"norm_stats": stats.to_json()}
    return [WindowCache.from_demos(with_last_actions(e, b.from_episode(e)), cfg, meta) for e in eps], stats


def loss_fell(run, factor: float = 0.25) -> tuple[float, float]:
    """(first, last): the mean training loss of a run's first 5 and last 20 logged steps; asserts that last is
    below ``factor`` × first."""
    first = float(np.mean([loss for _, loss in run.train_loss[:5]]))
    last = float(np.mean([loss for _, loss in run.train_loss[-20:]]))
    assert last < factor * first, (first, last)
    return first, last


def observation(cache, i: int) -> dict:
    """Window ``i`` of ``cache`` as the observation a policy's ``infer`` takes."""
    w = cache.window(i)
    return {"images": w.images, "proprio": w.proprio, "last_action": w.last_action,
            "instruction": cache.global_instruction[i], "subtask_instruction": w.subtask_instruction}

"""Shared helpers of the policy tests: window caches cut from real (cached) expert episodes."""

from __future__ import annotations

from pathlib import Path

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

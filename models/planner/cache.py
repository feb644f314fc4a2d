"""The detector's frames: a training cache (``backend/library/training_cache.py``) of a generated directory's
partitions, at the detector's image sizes, built on first use beside the planner's data.

    caches = partition_caches("data/episodes/full", "data/planner/cache/full", ["retriever_train"], config)
"""

from __future__ import annotations

from pathlib import Path

from models.planner.configuration_detector import DetectorConfig


def default_planner_cache(episodes_dir: str | Path, data_dir: str | Path = "data") -> Path:
    """``<data dir>/planner/cache/<name of the episodes dir>``: never inside the (maybe read-only) episodes dir."""
    return Path(data_dir) / "planner" / "cache" / Path(episodes_dir).resolve().name


def partition_caches(episodes_dir: str | Path, cache_dir: str | Path, partitions: list[str], config: DetectorConfig,
                     progress=None, max_episodes: dict[str, int] | None = None) -> list:
    """One opened ``TrainingCache`` per partition, building the missing ones (10 Hz rows, the config's cameras at
    its image sizes). ``max_episodes``: partition -> cache only its first N episodes (a sample to tune on; the
    pipeline's 2,400-episode policy_train, cached whole at 2.2 episodes/s, would take ~18 min). A cache built with
    another cap is rebuilt."""
    import json

    from backend.library.training_cache import TrainingCache, TrainingCacheConfig, build_cache

    cache_dir, max_episodes = Path(cache_dir), max_episodes or {}
    for p in partitions:
        index = cache_dir / p / "index.json"
        cap = max_episodes.get(p)
        if index.is_file() and json.loads(index.read_text()).get("max_episodes") == cap:
            continue
        build_cache(episodes_dir, TrainingCacheConfig(partitions=(p,), cameras=config.cameras,
                                                      sizes=dict(config.image_sizes), max_episodes=cap),
                    out=cache_dir, overwrite=index.is_file(), progress=progress)
    return [TrainingCache.open(cache_dir / p) for p in partitions]


__all__ = ["default_planner_cache", "partition_caches"]

"""A tiny library for the runs tests (API, schemathesis, browser): two real SingleArmGrasp expert episodes (cached),
the builder statistics beside them, and the policies a workbench would serve on it."""

from __future__ import annotations

from pathlib import Path

from backend.library import Library, LibraryConfig
from library_fixtures import cached_episode, write_builder_files

SMALL_CAMERAS = {"overhead": (80, 60), "wrist_left": (48, 36), "wrist_right": (48, 36)}
LIBRARY_SEEDS = (0, 1)


def tiny_run_library(cache_dir: Path, data_dir: Path) -> Library:
    """``data_dir`` holding a library of the two cached expert episodes (seeds 0 and 1, library partition)."""
    eps = [cached_episode(cache_dir, s) for s in LIBRARY_SEEDS]
    write_builder_files(data_dir, eps)
    lib = Library(LibraryConfig(data_dir=data_dir))
    for e in eps:
        lib.add_episode(e)
    return lib


def baby_choice(data_dir: Path):
    """An untrained baby text-action policy with phase-nn contexts over the library (its confidence is low, so
    it refreshes its context): a second, context-using policy beside nn-replay."""
    import torch

    from backend.runtime.rollout.context import PhaseNNContext
    from backend.runtime.rollout.pool import library_pool
    from backend.runtime.runs.policies import PolicyChoice
    from models.normalization import NormStats
    from models.policy.configuration_policy import PolicyConfig
    from models.policy.policy import TextActionPolicy

    torch.set_num_threads(1)
    cfg = PolicyConfig.baby()
    pool = library_pool(data_dir, cfg)
    stats = NormStats.from_json(pool.meta["norm_stats"])
    policy = TextActionPolicy.create(cfg, stats, pool.instructions(), seed=0)
    return PolicyChoice("baby", policy, PhaseNNContext(pool), "untrained baby text-action policy (tests)", True, pool)

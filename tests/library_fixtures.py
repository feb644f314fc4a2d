"""Shared helpers of the library tests: a real short expert episode, cheap copies of it, a fitted micro-demo builder."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest

from backend.library.microdemo import MicroDemoBuilder, MicroDemoConfig
from backend.library.schema import EpisodeData
from backend.library import NORM_STATS_FILE, WORKSPACE_FILE
from models.normalization import NormStats, WorkspaceBounds

TASK = "SingleArmGrasp"


def record_episode(seed: int = 0, partition: str = "library") -> EpisodeData:
    """One real scripted-expert episode with images (~150 frames, ~10 s on 2 cores)."""
    from sim import EnvConfig, make_env
    from sim.experts.runner import run_expert

    rec = run_expert(make_env(TASK, EnvConfig()), seed, record_images=True)
    assert rec.success, rec.failure
    return EpisodeData.from_record(rec, f"{TASK}-expert-{seed:06d}", partition)


def variant(ep: EpisodeData, episode_id: str, partition: str | None = None, source: str | None = None,
            frames: int | None = None) -> EpisodeData:
    """A copy of ``ep`` under another id (optionally another partition/source, or only its first ``frames``)."""
    out = copy.deepcopy(ep)
    out.episode_id = episode_id
    out.partition = partition or ep.partition
    out.source = source or ep.source
    if frames is not None:
        out.actions, out.proprio, out.gripper_pos = out.actions[:frames], out.proprio[:frames], out.gripper_pos[:frames]
        out.executed = None if out.executed is None else out.executed[:frames]
        out.images = {k: v[:frames] for k, v in out.images.items()}
        out.subtasks = [s for s in out.subtasks if s.start < frames]
        if out.subtasks:
            out.subtasks[-1].end = min(out.subtasks[-1].end, frames)
    return out


def fitted_stats(episodes: list[EpisodeData]) -> tuple[NormStats, WorkspaceBounds]:
    return (NormStats.fit([e.actions for e in episodes], [e.proprio for e in episodes]),
            WorkspaceBounds.fit([e.gripper_pos for e in episodes]))


def builder(episodes: list[EpisodeData], stride: int = 10) -> MicroDemoBuilder:
    stats, bounds = fitted_stats(episodes)
    return MicroDemoBuilder(MicroDemoConfig(stride=stride), stats, bounds)


def write_builder_files(data_dir: Path, episodes: list[EpisodeData]) -> None:
    """What the server's default micro-demo builder reads (``store.default_to_microdemos``)."""
    stats, bounds = fitted_stats(episodes)
    root = Path(data_dir) / "library"
    root.mkdir(parents=True, exist_ok=True)
    stats.save(root / NORM_STATS_FILE)
    bounds.save(root / WORKSPACE_FILE)


def save_episode(ep: EpisodeData, path: Path) -> None:
    from backend.library.episode_files import save_npz

    save_npz(ep, Path(path))


def load_episode(path: Path) -> EpisodeData:
    from backend.library.episode_files import load_npz

    return load_npz(Path(path))


def assert_same_arrays(a: EpisodeData, b: EpisodeData) -> None:
    for key in ("actions", "proprio", "gripper_pos"):
        np.testing.assert_array_equal(getattr(a, key), getattr(b, key))
    assert a.images.keys() == b.images.keys()
    for k in a.images:
        np.testing.assert_array_equal(a.images[k], b.images[k])


def cached_episode(cache_dir: Path, seed: int = 0, partition: str = "library") -> EpisodeData:
    """``record_episode`` once per version of the simulator's code: cached as ``.npz`` under ``cache_dir``
    (pytest's cache), keyed by a hash of ``sim/`` and the record schema."""
    import hashlib

    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha1()
    for f in sorted([*(root / "sim").rglob("*.py"), root / "backend/library/schema.py"]):
        h.update(f.read_bytes())
    path = Path(cache_dir) / f"{TASK}-{seed}-{partition}-{h.hexdigest()[:12]}.npz"
    if path.is_file():
        try:
            return load_episode(path)
        except Exception:  # a torn or stale file: record again
            path.unlink(missing_ok=True)
    ep = record_episode(seed, partition)
    save_episode(ep, path)
    return ep


def cache_dir(pytestconfig, tmp_path_factory) -> Path:
    """pytest's cache folder for recorded episodes (a temporary one when the cache plugin is off)."""
    cache = getattr(pytestconfig, "cache", None)
    return Path(cache.mkdir("icivla_library")) if cache is not None else tmp_path_factory.mktemp("episodes")


def fill(lib, episode: EpisodeData, build) -> list[EpisodeData]:
    """Adds ep-a (library, expert), ep-b (policy_train, teleop), each the first 100 frames of ``episode``, and ep-c
    (library, expert, first 50 frames) to ``lib``; returns them."""
    eps = [variant(episode, "ep-a", frames=100),
           variant(episode, "ep-b", frames=100, partition="policy_train", source="teleop"),
           variant(episode, "ep-c", frames=50)]
    for ep in eps:
        lib.add_episode(ep, build(ep))
    return eps


# --- fixtures of the store tests (import them by name: `from library_fixtures import build, episode`) ----------------


@pytest.fixture(scope="module")
def episode(pytestconfig, tmp_path_factory) -> EpisodeData:
    """The cached real expert episode as ep-a."""
    return variant(cached_episode(cache_dir(pytestconfig, tmp_path_factory), seed=0), "ep-a")


@pytest.fixture(scope="module")
def build(episode):
    """The micro-demo builder fitted on ``episode``, as a function of an episode."""
    return builder([episode]).from_episode

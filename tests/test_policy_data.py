"""The policy's data pipeline on a real Library: micro-demos decoded once into a memory-mapped window cache, and
the same-subtask phase-neighbour context provider."""

from __future__ import annotations

import numpy as np
import pytest

from backend.library import Library, LibraryConfig
from library_fixtures import builder, cache_dir, cached_episode, variant
from models.policy.configuration_policy import PolicyConfig
from models.policy.contexts import make_provider
from models.policy.data import WindowCache
from models.policy.policy import TextActionPolicy

CFG = PolicyConfig.baby()


@pytest.fixture(scope="module")
def library(pytestconfig, tmp_path_factory):
    ep0 = cached_episode(cache_dir(pytestconfig, tmp_path_factory), 0)
    ep1 = cached_episode(cache_dir(pytestconfig, tmp_path_factory), 1)
    b = builder([ep0, ep1])
    lib = Library(LibraryConfig(data_dir=tmp_path_factory.mktemp("lib"), keep_frames=False))
    for ep in (ep0, ep1, variant(ep1, "SingleArmGrasp-expert-900001")):
        lib.add_episode(ep, b.from_episode(ep))
    return lib, b


def test_window_cache_from_library_round_trips_memory_mapped(library, tmp_path):
    lib, b = library
    demos = lib.demos(partition="library")
    cache = WindowCache.from_demos(demos, CFG, {"norm_stats": b.codec.stats.to_json()})
    assert len(cache) == len(demos)
    for cam, (w, h) in CFG.image_sizes.items():
        assert cache.images[cam].shape == (len(demos), h, w, 3) and cache.images[cam].dtype == np.uint8
    cache.save(tmp_path / "c")
    back = WindowCache.load(tmp_path / "c")
    assert isinstance(back.images["overhead"], np.memmap)  # an epoch reads pixels, never JPEG
    np.testing.assert_array_equal(back.images["overhead"], cache.images["overhead"])
    np.testing.assert_array_equal(back.actions, np.stack([d.actions for d in demos]))
    assert back.demo_id == [d.demo_id for d in demos]
    with pytest.raises(ValueError, match="rebuild"):
        back.check_fits(PolicyConfig())
    # a get_demo dict (images=True) feeds the policy the same pixels as the cache
    pol = TextActionPolicy.create(CFG, b.codec.stats, cache.instructions())
    w = pol.window_from_demo(lib.get_demo(demos[3].demo_id, images=True))
    np.testing.assert_array_equal(w.images["wrist_left"], cache.images["wrist_left"][3])
    with pytest.raises(ValueError, match="images=True"):
        pol.window_from_demo(lib.get_demo(demos[3].demo_id))


def test_phase_neighbours_come_from_other_episodes_of_the_same_subtask(library):
    lib, _ = library
    cache = WindowCache.from_demos(lib.demos(), CFG)
    prov = make_provider("phase-nn", cache, cache)
    wrong = make_provider("wrong-phase", cache, cache)
    for qi in range(0, len(cache), 3):
        ctx = prov(qi, 3)
        assert len(ctx) == 3
        assert all(cache.episode_id[c] != cache.episode_id[qi] for c in ctx)
        assert all(cache.subtask_name[c] == cache.subtask_name[qi] for c in ctx)
        d = [abs(cache.phase[c] - cache.phase[qi]) for c in ctx]
        assert d == sorted(d, reverse=True)  # closest demo last, right before the query
        far = wrong(qi, 1)[0]
        assert abs(cache.phase[far] - cache.phase[qi]) >= max(d) - 1e-6
        rng_ctx = prov(qi, 2, np.random.default_rng(qi))
        assert all(cache.subtask_name[c] == cache.subtask_name[qi] for c in rng_ctx)
    with pytest.raises(NotImplementedError, match="RD-Encoder"):
        make_provider("retriever-no-dtw", cache, cache)

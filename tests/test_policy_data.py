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


def _no_context_needs_no_library_windows(episodes, data_dir):
    """`policy train` of a variant without context caches the query windows only: a data dir whose library holds
    statistics but no micro-demos will do; a variant with context is told the library is empty."""
    from argparse import Namespace

    from models.policy.train_data import load_caches

    args = Namespace(train_cache=None, episodes=str(episodes), window_stride=None, cache_workers=1, json=True)
    train_c, pool_c, val_c, _, meta = load_caches(args, CFG, data_dir, need_pool=False)
    assert pool_c is None and len(train_c) > 0 and len(val_c) > 0 and meta["library_version"] == 0
    with pytest.raises(ValueError, match="no micro-demos"):
        load_caches(args, CFG, data_dir, need_pool=True)


def test_episode_caches_split_over_processes_equal_the_serial_one(tmp_path, capsys):
    """`policy train --cache-workers 2` decodes contiguous runs of episodes in two processes and joins them in
    episode order: the cache is the serial one, window for window; its progress bar counts every episode."""
    from backend.library.build import fit_training_stats, install_stats
    from backend.library.generate import generate
    from backend.library.generate_config import GenerateConfig
    from models.policy.cache_build import episodes_cache
    from models.policy.data import demos_from_episodes

    cams = {"overhead": (64, 48), "wrist_left": (48, 36), "wrist_right": (48, 36)}
    out = tmp_path / "episodes"
    generate(GenerateConfig(name="t", tasks=("SingleArmGrasp",), camera_sizes=cams,
                            episodes={"policy_train": 3, "validation": 1}), out, workers=2)
    install_stats(tmp_path, *fit_training_stats(out))
    _no_context_needs_no_library_windows(out, tmp_path)
    serial = episodes_cache(out, "policy_train", tmp_path, CFG, {"source": "x"})
    capsys.readouterr()
    split = episodes_cache(out, "policy_train", tmp_path, CFG, {"source": "x"}, workers=2, progress=True)
    err = capsys.readouterr().err.replace("\r", "\n").splitlines()
    assert any(line.startswith("cache policy_train: 100%") and "3/3" in line for line in err), err[-3:]
    assert len(serial) == len(split) == sum(1 for _ in demos_from_episodes(out, "policy_train", tmp_path))
    assert len(set(serial.episode_id)) == 3 and serial.text == split.text and split.meta["source"] == "x"
    for name in ("subtask_index", "phase", "proprio", "actions", "last_action", "goal"):
        np.testing.assert_array_equal(getattr(serial, name), getattr(split, name))
    for cam in CFG.cameras:
        np.testing.assert_array_equal(serial.images[cam], split.images[cam])
    # in parts of one episode each, joined on disk at `out` (bounded memory): still the serial cache
    parts = episodes_cache(out, "policy_train", tmp_path, CFG, {"source": "x"}, workers=2, part_episodes=1,
                           out=tmp_path / "joined")
    assert (tmp_path / "joined" / "meta.json").is_file() and isinstance(parts.images[CFG.cameras[0]], np.memmap)
    assert parts.text == serial.text and parts.meta == split.meta
    for name in ("subtask_index", "phase", "proprio", "actions", "last_action", "goal"):
        np.testing.assert_array_equal(getattr(serial, name), getattr(parts, name))
    for cam in CFG.cameras:
        np.testing.assert_array_equal(serial.images[cam], parts.images[cam])
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".joined.parts")]  # its parts are gone
    # a build killed midway keeps its saved parts: the rerun decodes only the others (here part 0 was "saved
    # before the kill", doctored so that its reuse shows)
    n0 = sum(1 for e in serial.episode_id if e == serial.episode_id[0])
    first = serial.subset(range(n0))
    first.phase = np.asarray(first.phase) + 10.0
    first.save(tmp_path / ".resumed.parts-3" / "part0000")
    resumed = episodes_cache(out, "policy_train", tmp_path, CFG, {"source": "x"}, workers=2, part_episodes=1,
                             out=tmp_path / "resumed")
    np.testing.assert_array_equal(resumed.phase[:n0], serial.phase[:n0] + 10.0)
    np.testing.assert_array_equal(resumed.phase[n0:], serial.phase[n0:])
    assert not (tmp_path / ".resumed.parts-3").exists()
    # join_saved == concat, also where a part lacks an optional column (its rows become NaN)
    from models.policy.cache_build import join_saved
    from models.policy.data import WindowCache

    a, b = serial.subset(range(3)), serial.subset(range(3, len(serial)))
    b.goal = None
    joined = WindowCache.load(join_saved([a.save(tmp_path / "a"), b.save(tmp_path / "b")], tmp_path / "ab"))
    ref = WindowCache.concat([a, b])
    assert np.isnan(joined.goal[3:]).all() and joined.text == ref.text and len(joined) == len(serial)
    for name in ("subtask_index", "phase", "proprio", "actions", "last_action", "goal"):
        np.testing.assert_array_equal(getattr(ref, name), getattr(joined, name))
    for cam in CFG.cameras:
        np.testing.assert_array_equal(ref.images[cam], joined.images[cam])
    two = list(demos_from_episodes(out, "policy_train", tmp_path, episodes=slice(1, 3)))
    assert {d.episode_id for d in two} == set(serial.episode_id) - {serial.episode_id[0]}

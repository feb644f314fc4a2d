"""The library's vector column and ``Library.search`` (the in-memory exact index) against LanceDB's own scan, on a
real expert episode."""

from __future__ import annotations

import numpy as np
import pytest

from backend.library import Library, LibraryConfig, NotFound
from library_fixtures import build, episode, fill, variant  # noqa: F401 (build, episode: pytest fixtures)


@pytest.fixture
def filled(tmp_path, episode, build):
    lib = Library(LibraryConfig(data_dir=tmp_path, compact_every=0))
    return lib, fill(lib, episode, build)


def test_vectors_are_null_until_set_then_searchable(filled):
    lib, _ = filled
    rows, total = lib.list_demos(limit=1000)
    assert not any(r["has_vector"] for r in rows)
    assert lib.search(np.zeros(256), k=5) == []  # null vectors are skipped
    ids = [r["demo_id"] for r in rows[:6]]
    vecs = np.random.default_rng(0).normal(size=(6, 256)).astype(np.float32)
    assert lib.set_vectors(ids, vecs) == 6
    assert lib.stats()["n_vectors"] == 6
    assert sum(r["has_vector"] for r in lib.list_demos(limit=1000)[0]) == 6
    got = lib.vectors(ids[:2] + [rows[-1]["demo_id"]])
    np.testing.assert_allclose(got[ids[0]], vecs[0])
    assert got[rows[-1]["demo_id"]] is None
    hits = lib.search(vecs[3] + 0.01, k=3)
    assert hits[0]["demo_id"] == ids[3] and len(hits) == 3
    assert lib.search(vecs[3], k=3, exclude_episode=rows[3]["episode_id"]) == [] or all(
        h["episode_id"] != rows[3]["episode_id"] for h in lib.search(vecs[3], k=3, exclude_episode=rows[3]["episode_id"]))
    assert all(h["subtask_name"] == "reach_cube" for h in lib.search(vecs[3], k=10, subtask="reach_cube"))
    with pytest.raises(ValueError, match=r"vectors: expected shape \(2, 256\), got \(2, 8\)"):
        lib.set_vectors(ids[:2], np.zeros((2, 8)))
    with pytest.raises(NotFound, match="unknown micro-demos"):
        lib.set_vectors(["nope/0/0"], np.zeros((1, 256)))
    assert lib.history(limit=1)[0]["op"] == "set_vectors"


def lance_reference(lib, q, k, **filters):
    """LanceDB's own exact (flat) search on the committed table: the result ``Library.search`` must equal."""
    from backend.library.query import Filters
    from backend.library.table_schema import sql_str

    f = Filters(filters.get("task"), filters.get("subtask"), filters.get("partition"))
    if filters.get("exclude_episode"):
        f.extra.append(f"episode_id != {sql_str(filters['exclude_episode'])}")
    s = lib.snapshot().demos.search(np.asarray(q, np.float32), vector_column_name="vector").select(
        ["demo_id"]).limit(k)
    if f.where():
        s = s.where(f.where(), prefilter=True)
    return [(r["demo_id"], r["_distance"]) for r in s.to_arrow().to_pylist()]


def assert_same_search(lib, rng, n=6):
    rows, _ = lib.list_demos(limit=1000)
    for r in rng.choice(rows, n):
        for filt in ({}, {"subtask": r["subtask_name"]}, {"task": r["task"], "partition": "library",
                                                             "exclude_episode": r["episode_id"]}):
            q = rng.normal(size=256)
            got = [(h["demo_id"], h["_distance"]) for h in lib.search(q, 4, **filt)]
            want = lance_reference(lib, q, 4, **filt)
            assert [g[0] for g in got] == [w[0] for w in want], filt
            np.testing.assert_allclose([g[1] for g in got], [w[1] for w in want], rtol=1e-4)


def test_search_follows_every_commit_without_reloading(filled, episode, build, tmp_path):
    """Library.search (the in-memory exact index) equals LanceDB's own scan after add, set_vectors, relabel and
    delete; in-process commits are applied to the index, not reloaded; another process's set_vectors is seen."""
    lib, _ = filled
    rng = np.random.default_rng(0)
    rows, _ = lib.list_demos(limit=1000)
    lib.set_vectors([r["demo_id"] for r in rows], rng.normal(size=(len(rows), 256)))
    assert_same_search(lib, rng)
    assert lib.live_index.full_loads == 1
    vec = lambda demos: np.random.default_rng(len(demos)).normal(size=(len(demos), 256))  # noqa: E731
    lib.set_embedder(vec)  # embed on insert: the new episode's vectors come in its add commit
    ep = variant(episode, "ep-d", frames=60)
    lib.add_episode(ep, build(ep))
    new = lib.list_demos(episode_id="ep-d")[0][0]
    v = lib.vectors([new["demo_id"]])[new["demo_id"]]
    assert lib.search(v, 1)[0]["demo_id"] == new["demo_id"]  # found at once
    lib.relabel("ep-d", {0: {"name": "renamed"}})
    assert lib.search(v, 1, subtask="renamed")[0]["demo_id"] == new["demo_id"]
    assert_same_search(lib, rng)
    lib.delete_episode("ep-d")
    assert all(h["episode_id"] != "ep-d" for h in lib.search(v, 50))
    assert_same_search(lib, rng)
    assert lib.live_index.full_loads == 1  # every commit above was applied, none reloaded the column
    other = Library(LibraryConfig(data_dir=lib.data_dir, compact_every=0))  # another process's write
    ids = [r["demo_id"] for r in lib.list_demos(limit=1000)[0][:3]]
    other.set_vectors(ids, np.ones((3, 256)))
    assert {h["demo_id"] for h in lib.search(np.ones(256), 3)} == set(ids)
    assert_same_search(lib, rng)
    with pytest.raises(ValueError, match="256 values"):
        lib.search(np.zeros(3))

"""Reads answered from the committed state: ``ReadCache`` (the API's encoded answers per library state) and the
commit log's cached head, which must still see every commit — this object's at once, another process's too."""

from __future__ import annotations

import time

import pytest
from pydantic import BaseModel

from backend.api.read_cache import ReadCache
from backend.library import Library, LibraryConfig
from library_fixtures import cache_dir, cached_episode, variant, write_builder_files


class Page(BaseModel):
    n: int


def test_answers_are_reused_within_a_state_and_dropped_at_the_next():
    cache = ReadCache(max_bytes=64)
    assert cache.lookup(1, ("a",)) is None
    r = cache.store(1, ("a",), Page(n=1))
    assert r.body == b'{"n":1}' and r.media_type == "application/json"
    assert cache.lookup(1, ("a",)).body == b'{"n":1}' and cache.hits == 1
    assert cache.lookup(2, ("a",)) is None  # a commit happened: nothing of state 1 is served
    cache.store(1, ("a",), Page(n=1))  # a late answer of an older state is not kept
    assert cache.lookup(2, ("a",)) is None
    for i in range(10):  # at most max_bytes: the least recently used go first
        cache.store(2, ("img", i), b"x" * 20, "image/jpeg")
    kept = [i for i in range(10) if cache.lookup(2, ("img", i)) is not None]
    assert kept == [7, 8, 9]


@pytest.fixture(scope="module")
def episode(pytestconfig, tmp_path_factory):
    return variant(cached_episode(cache_dir(pytestconfig, tmp_path_factory), seed=0), "rc-0", frames=30)


def test_a_reader_sees_every_commit_of_another_writer(tmp_path, episode):
    write_builder_files(tmp_path, [episode])
    reader, writer = Library(LibraryConfig(data_dir=tmp_path)), Library(LibraryConfig(data_dir=tmp_path))
    seq0 = reader.snapshot().seq
    time.sleep(0.1)  # the commit log has settled: the reader now trusts its cached head while nothing changes
    assert reader.snapshot().seq == seq0
    writer.add_episode(variant(episode, "rc-1"))
    assert reader.snapshot().seq == seq0 + 1 and reader.has_episode("rc-1")  # at once, no settling needed
    time.sleep(0.1)
    writer.add_episode(variant(episode, "rc-2"))
    time.sleep(0.1)
    assert reader.snapshot().seq == seq0 + 2
    writer.delete_episode("rc-1")
    assert reader.list_episodes()[1] == 1
    reader.add_episode(variant(episode, "rc-3"))  # its own commit: seen by its next read
    assert [r["episode_id"] for r in reader.list_episodes()[0]] == ["rc-2", "rc-3"]

"""Compaction deletes old table versions (``CommitLog.compact``, ``prune_age``, ``icivla library compact``)."""

from __future__ import annotations

import json
from datetime import datetime, timedelta

import numpy as np
import pytest

from app.cli import main
from backend.library import Library, LibraryConfig, NotFound
from backend.library.commit_log import PRUNE_MARGIN, prune_age
from library_fixtures import builder, cache_dir, cached_episode, variant


@pytest.fixture(scope="module")
def episode(pytestconfig, tmp_path_factory):
    return variant(cached_episode(cache_dir(pytestconfig, tmp_path_factory), seed=0), "ep-a")


def filled(data_dir, episode, n: int = 4, **config) -> Library:
    """A library of ``n`` copies of the episode, embedded once (the rewrite a served retriever does)."""
    lib = Library(LibraryConfig(data_dir=data_dir, compact_every=0, **config))
    build = builder([episode]).from_episode
    for i in range(n):
        e = variant(episode, f"p-{i}", frames=80)
        lib.add_episode(e, build(e))
    ids = [r["demo_id"] for r in lib.list_demos(limit=10_000)[0]]
    lib.set_vectors(ids, np.random.default_rng(0).standard_normal((len(ids), 256)).astype(np.float32))
    return lib


def deleted(versions: list[dict], age: timedelta | None, now: datetime) -> list[int]:
    """The versions LanceDB's clean-up removes for ``cleanup_older_than=age`` (never the latest)."""
    if age is None:
        age = timedelta(days=7)
    latest = max(v["version"] for v in versions)
    return [v["version"] for v in versions if v["timestamp"] < now - age and v["version"] != latest]


def test_prune_age_keeps_what_was_superseded_recently():
    now = datetime(2026, 12, 24, 12, 0, 0)
    at = {1: -7200, 2: -3600, 3: -900, 4: -300, 5: -30}  # seconds before now each version was made
    versions = [{"version": k, "timestamp": now + timedelta(seconds=s)} for k, s in at.items()]
    # keep 10 min: v3 was superseded 5 min ago (by v4) and is kept; v2 went 15 min ago (v3 arrived) and goes
    assert deleted(versions, prune_age(versions, 600, now), now) == [1, 2]
    # keep 1 h: v2 left the head at -900 s, within the hour; v1 at -3600 s, just outside it
    assert deleted(versions, prune_age(versions, 3600, now), now) == [1]
    assert deleted(versions, prune_age(versions, 0, now), now) == [1, 2, 3, 4]
    assert prune_age(versions, None, now) is None  # LanceDB's own default
    # an idle library: the latest version was made a day ago; the compaction now supersedes it, so it is kept
    old = [{"version": k, "timestamp": now - timedelta(days=1, seconds=1000 * (3 - k))} for k in (1, 2, 3)]
    assert deleted(old, prune_age(old, 600, now), now) == [1, 2]
    # the margin covers the clean-up's clock running on: versions made just before the oldest kept one stay too
    close = [{"version": k, "timestamp": now - timedelta(days=1, seconds=3 - k)} for k in (1, 2, 3)]
    assert PRUNE_MARGIN > timedelta(seconds=3) and deleted(close, prune_age(close, 600, now), now) == []


def test_compaction_prunes_old_versions_and_keeps_every_row(tmp_path, episode):
    lib = filled(tmp_path, episode)
    rows_before = lib.list_demos(limit=10_000)[0]
    vectors_before = lib.vectors()
    seq_of_first_add = min(h["seq"] for h in lib.history() if h["op"] == "add")
    assert lib.snapshot(seq_of_first_add).episodes.count_rows() == 1  # time travel works before pruning

    kept = lib.compact()  # the default keeps 10 min of versions: all of them here
    assert kept["keep_versions_s"] == 600
    assert lib.snapshot(seq_of_first_add).episodes.count_rows() == 1

    res = lib.compact(keep_versions_s=0)
    assert res["bytes_after"] < 0.6 * res["bytes_before"], res  # the versions' copies of the images are gone
    with pytest.raises(NotFound, match="pruned"):
        lib.snapshot(seq_of_first_add)
    assert lib.list_demos(limit=10_000)[0] == rows_before
    after = lib.vectors()
    assert after.keys() == vectors_before.keys()
    assert all(np.array_equal(after[k], vectors_before[k]) for k in after)
    assert [h["op"] for h in lib.history(limit=2)] == ["compact", "compact"]

    # a second process opening the pruned library sees the same rows and can write to it
    other = Library(LibraryConfig(data_dir=tmp_path, compact_every=0))
    assert other.counts() == lib.counts()
    e = variant(episode, "p-new", frames=60)
    other.add_episode(e, builder([episode]).from_episode(e))
    assert lib.counts()[1] == 5 and lib.has_episode("p-new")


def test_keep_versions_config_is_validated(tmp_path):
    with pytest.raises(ValueError, match="keep_versions_s"):
        LibraryConfig(data_dir=tmp_path, keep_versions_s=-1)


def test_cli_compact_reports_sizes(tmp_path, episode, capsys):
    lib = filled(tmp_path, episode, n=3)
    n = lib.counts()
    del lib
    assert main(["library", "compact", "--data-dir", str(tmp_path), "--keep-versions-s", "0", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["keep_versions_s"] == 0 and res["bytes_after"] < res["bytes_before"]
    assert Library(LibraryConfig(data_dir=tmp_path)).counts() == n
    assert main(["library", "compact", "--data-dir", str(tmp_path), "--keep-versions-s", "-5"]) == 2
    assert "must be >= 0" in capsys.readouterr().err

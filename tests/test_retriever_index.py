"""The live index on a real LanceDB library: every item embedded into the vector column; an episode added after
training is found by search at once, with no rebuild; filters, scores, deletion; dimension mismatch is refused."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from backend.library import Library, LibraryConfig
from models.retriever.configuration_retriever import RetrieverConfig
from models.retriever.embedder import Embedder, Query
from models.retriever.errors import CheckpointError
from models.retriever.index import Retriever, embed_episode, index_library, insert_hook
from retriever_fixtures import synthetic_episode, toy_builder


@pytest.fixture()
def setup(tmp_path):
    torch.set_num_threads(1)
    emb = Embedder.create(RetrieverConfig.baby(), np.zeros(14), np.ones(14))
    lib = Library(LibraryConfig(data_dir=tmp_path, vector_dim=emb.dim, keep_frames=False))
    b = toy_builder()
    for s in range(3):
        ep = synthetic_episode(s, "library")
        lib.add_episode(ep, b.from_episode(ep))
    return emb, lib, b


def test_index_then_add_is_searchable_without_rebuild(setup):
    emb, lib, b = setup
    res = index_library(lib, emb)
    assert res == {"embedded": lib.counts()[0], "total_demos": lib.counts()[0]}
    assert all(v is not None for v in lib.vectors().values())
    r = Retriever(lib, emb)
    ep = synthetic_episode(50, "library")
    demos = b.from_episode(ep)
    d = demos[4]
    query = Query(d.global_instruction, d.subtask_instruction, {c: ep.images[c][d.start] for c in ep.images},
                  d.proprio)
    before = r.retrieve(query, k=3)
    assert len(before) == 3 and all(not i.startswith(ep.episode_id) for i, _ in before)
    scores = [s for _, s in before]
    assert scores == sorted(scores, reverse=True) and all(-1.0 <= s <= 1.0 + 1e-6 for s in scores)
    qv, stored = emb.embed(query), lib.vectors([i for i, _ in before])
    np.testing.assert_allclose(scores, [float(stored[i] @ qv) for i, _ in before], atol=1e-5)  # score = cosine
    added = lib.add_episode(ep, demos)  # a new item after training and indexing
    assert insert_hook(emb)(lib, added) == len(demos)  # embed-on-insert: its vectors only, nothing rebuilt
    top_id, top_score = r.retrieve(query, k=1)[0]
    assert top_id == d.demo_id and top_score > 0.99  # found at once
    only = r.retrieve(query, k=5, exclude_episode=ep.episode_id, subtask=d.subtask_name)
    assert only and all(not i.startswith(ep.episode_id) for i, _ in only)
    assert all(lib.get_demo(i)["subtask_name"] == d.subtask_name for i, _ in only)
    lib.delete_episode(ep.episode_id)  # its vectors go with it
    assert r.retrieve(query, k=1)[0][0] != d.demo_id
    with pytest.raises(ValueError, match="k must be"):
        r.retrieve(query, k=0)


def test_only_missing_and_dimension_check(setup, tmp_path):
    emb, lib, b = setup
    ep = synthetic_episode(9, "library")
    lib.add_episode(ep, b.from_episode(ep))
    assert embed_episode(lib, emb, ep.episode_id) == len(b.from_episode(ep))
    res = index_library(lib, emb, only_missing=True)
    assert res["embedded"] == lib.counts()[0] - len(b.from_episode(ep))
    wide = Library(LibraryConfig(data_dir=tmp_path / "wide", vector_dim=256, keep_frames=False))
    with pytest.raises(CheckpointError, match="256-d"):
        Retriever(wide, emb)

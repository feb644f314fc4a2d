"""The encoder: the query path cannot see actions or waypoints; checkpoints round-trip and fail clearly when corrupt
or mismatched; the pinned MiniLM reproduces sentence-transformers' vectors; the word path separates open/close."""

from __future__ import annotations

import inspect
import json
import shutil

import numpy as np
import pytest
import torch

from models.retriever.checkpoint import load_checkpoint, read_provenance, save_checkpoint
from models.retriever.configuration_retriever import RetrieverConfig
from models.retriever.embedder import Embedder
from models.retriever.errors import CheckpointError
from models.retriever.losses import info_nce
from models.retriever.text_encoder import MiniLM, TextCache, word_ids
from retriever_fixtures import synthetic_episode, toy_demos


@pytest.fixture(scope="module")
def emb():
    torch.set_num_threads(1)
    return Embedder.create(RetrieverConfig.baby(), np.zeros(14), np.ones(14))


class _NoFuture:
    """A micro-demo whose actions, action text and waypoints raise when read."""

    def __init__(self, demo):
        self._d = demo

    def __getattr__(self, name):
        if name in ("actions", "action_text", "waypoints"):
            raise AssertionError(f"the encoder read {name}")
        return getattr(self._d, name)


def test_query_path_takes_observations_only(emb):
    params = list(inspect.signature(Embedder.embed_query).parameters)
    assert params == ["self", "global_instruction", "subtask_instruction", "images", "proprio"]
    assert not any(w in p for p in params for w in ("action", "waypoint", "future", "demo"))
    demos = toy_demos([1], "library")
    guarded = [_NoFuture(d) for d in demos]
    v = emb.embed_demos(guarded)  # the library path reads the same four fields only
    np.testing.assert_allclose(v, emb.embed_demos(demos), atol=1e-6)
    assert v.shape == (len(demos), 32) and np.allclose(np.linalg.norm(v, axis=1), 1.0, atol=1e-5)
    ep = synthetic_episode(1, "library")
    d = demos[3]
    images = {c: ep.images[c][d.start] for c in ep.images}  # raw frames, as the robot sees them
    q = emb.embed_query(d.global_instruction, d.subtask_instruction, images, d.proprio)
    assert q.shape == (32,) and float(q @ v[3]) > 0.99  # the same observation lands on its own library item
    with pytest.raises(ValueError, match="lack cameras"):
        emb.embed_query("a", "b", {"overhead": images["overhead"]}, d.proprio)
    with pytest.raises(ValueError, match="14"):
        emb.embed_query("a", "b", images, np.zeros(7))


def test_checkpoint_round_trip_and_clear_errors(emb, tmp_path):
    demos = toy_demos([2], "library")
    path = save_checkpoint(emb, tmp_path / "ck", {"command": "test", "seeds": [0]})
    back = load_checkpoint(path)
    np.testing.assert_allclose(back.embed_demos(demos), emb.embed_demos(demos), atol=1e-6)
    assert read_provenance(path)["command"] == "test"
    with pytest.raises(CheckpointError, match="library's vector column is 256-d"):
        load_checkpoint(path, expect_dim=256)
    bad = tmp_path / "corrupt"
    shutil.copytree(path, bad)
    raw = bytearray((bad / "model.safetensors").read_bytes())
    raw[-10:] = bytes(b ^ 0xFF for b in raw[-10:])
    (bad / "model.safetensors").write_bytes(bytes(raw))
    with pytest.raises(CheckpointError, match="corrupt"):
        load_checkpoint(bad)
    other = tmp_path / "mismatch"
    shutil.copytree(path, other)
    meta = json.loads((other / "config.json").read_text())
    meta["retriever"]["keypoints"] = 5  # the config now builds a model these weights do not fit
    (other / "config.json").write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match="do not fit"):
        load_checkpoint(other)
    (other / "config.json").write_text("{not json")
    with pytest.raises(CheckpointError, match="not valid JSON"):
        load_checkpoint(other)
    with pytest.raises(CheckpointError, match="missing"):
        load_checkpoint(tmp_path / "nowhere")


def test_minilm_is_pinned_and_matches_sentence_transformers():
    m = MiniLM.load()
    v = m.encode(["open the drawer", "close the drawer"])
    # the first values sentence-transformers 6.3.0 gives for "open the drawer" with the same weights
    np.testing.assert_allclose(v[0, :6], [-0.023703, 0.036213, -0.041885, 0.012302, -0.048233, 0.043937], atol=2e-5)
    assert float(v[0] @ v[1]) == pytest.approx(0.9047, abs=1e-3)  # off the shelf, open ≈ close


def test_word_path_learns_to_separate_open_from_close():
    cfg = RetrieverConfig.baby()
    cache = TextCache(None)
    texts = ["open the drawer with the left gripper", "close the drawer with the left gripper"]
    ids = torch.from_numpy(word_ids(texts, cfg.word_buckets, 16))
    from models.retriever.modeling_retriever import TextTower

    tower = TextTower(cfg)
    t = torch.zeros(2, 2, 384)
    words = torch.stack([ids, ids], 1)  # (2, 2, L): same string as global and subtask
    opt = torch.optim.Adam(tower.parameters(), lr=1e-2)

    def cos():
        e = torch.nn.functional.normalize(tower(t, words), dim=-1)
        return e, float((e[0] @ e[1]).detach())

    before = cos()[1]
    for _ in range(50):
        e, _ = cos()
        loss = info_nce(e[:1], e[:1], e[1:].unsqueeze(0), tau=0.07)  # push close away from open
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert before > 0.5 and cos()[1] < 0.1  # the shared words made them alike; "open" and "close" now differ
    assert len(cache.get(texts + texts)) == 4 and len(cache) == 2  # one row per input, each unique string once

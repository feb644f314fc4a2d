"""A tiny mining run on a tiny library (procedural reach-and-lift episodes cut by the real micro-demo builder) raises
Recall@1 over its base encoder; the per-cycle log; a killed run resumes from its last checkpoint."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from models.retriever.configuration_retriever import MiningConfig, RetrieverConfig
from models.retriever.data import DemoSet
from models.retriever.embedder import Embedder
from models.retriever.errors import MiningError
from models.retriever.evaluate import RecallBench
from models.retriever.mining import mine
from models.retriever.train import Validation, train_retriever
from retriever_fixtures import toy_demos

CFG = MiningConfig(top_k=64, n_negatives=7, batch_size=32, epochs_per_cycle=6, max_cycles=2, lr=3e-3, threads=1,
                   epsilon=0.0)


@pytest.fixture(scope="module")
def toy():
    torch.set_num_threads(1)
    train, lib, val = (toy_demos(range(0, 16), "retriever_train"), toy_demos(range(100, 110), "library"),
                       toy_demos(range(200, 206), "validation"))
    emb = Embedder.create(RetrieverConfig.baby(), np.zeros(14), np.ones(14))
    qs, ls = DemoSet.pair(val, lib)
    return emb, DemoSet(train), emb.table(train), Validation(RecallBench.build(qs, ls), emb.table(val), emb.table(lib))


def test_mined_triplets_follow_their_definitions(toy):
    emb, ds, table, _ = toy
    cfg = MiningConfig(top_k=16, n_negatives=7)
    m = mine(emb.embed_table(table), ds, cfg, np.random.default_rng(0))
    assert (m.positive >= 0).all() and (ds.episode[m.positive] != ds.episode).all()  # other episodes only
    for i in range(0, len(ds), 17):
        neg = m.negatives[i][m.negatives[i] >= 0]
        assert len(neg) == 7 and m.positive[i] not in neg
        assert (ds.subtask[neg] == ds.subtask[i]).all() and (ds.episode[neg] != ds.episode[i]).all()
        assert (np.abs(ds.phase[neg] - ds.phase[i]) >= cfg.phase_gap).all()
    no_dtw = mine(emb.embed_table(table), ds, MiningConfig(top_k=16, no_dtw=True), np.random.default_rng(0))
    assert np.isnan(no_dtw.positive_cost).all() and (no_dtw.positive != m.positive).any()
    whole = mine(emb.embed_table(table), ds, MiningConfig(no_semantic_filter=True), np.random.default_rng(0))
    assert (ds.task[whole.positive] == ds.task).all()  # DTW over the whole same-task pool
    assert (whole.positive_cost <= m.positive_cost + 1e-12).all()  # ... so never worse than within the top 16


def test_mining_raises_recall_at_1_and_resumes(toy, tmp_path):
    emb, ds, table, val = toy

    class Kill(Exception):
        pass

    def kill_after_first(event, **info):
        if event == "cycle" and info["cycle"] == 1:
            raise Kill

    with pytest.raises(Kill):
        train_retriever(tmp_path, emb, ds, table, CFG, val=val, progress=kill_after_first, log=lambda s: None)
    logs = []
    state = train_retriever(tmp_path, Embedder.create(RetrieverConfig.baby(), np.zeros(14), np.ones(14)), ds, table,
                            CFG, val=val, log=logs.append)
    assert any("resuming" in line and "after cycle 1" in line for line in logs)
    assert [c["cycle"] for c in state["cycles"]] == [1, 2] and "max_cycles" in state["stopped"]
    c1, c2 = state["cycles"]
    assert c1["loss_last_epoch"] < c1["loss_first_epoch"]  # the loss falls
    assert c2["changed"] is not None and 0.0 <= c2["changed"] <= 1.0
    base, final = state["base"]["recall"]["recall@1"], c2["recall"]["recall@1"]
    assert final >= base + 5.0, (base, final)  # seen: 26.4 → ~32-35 on 72 validation queries
    assert (tmp_path / "cycle_2" / "model.safetensors").is_file()
    with pytest.raises(MiningError, match="other settings"):
        train_retriever(tmp_path, emb, ds, table, MiningConfig(**{**CFG.to_dict(), "tau": 0.1}), log=lambda s: None)


def test_recall_report_ladder_takes_its_semantic_rung_from_the_no_dtw_run(toy, tmp_path):
    """`icivla retriever eval`'s report: the paper's "+ semantic filter" rung is the encoder trained on the semantic
    filter's positives (the no_dtw run); the query-time instruction filter is its own row, with how often it keeps
    the relevant item; the files are written."""
    from dataclasses import replace

    from models.retriever.report import EvalData, recall_report, write_report

    emb, ds, table, val = toy
    one = replace(CFG, max_cycles=1, epochs_per_cycle=2)
    for name, cfg in (("full", one), ("no_dtw", replace(one, no_dtw=True))):
        train_retriever(tmp_path / name, Embedder.create(RetrieverConfig.baby(), np.zeros(14), np.ones(14)), ds,
                        table, cfg, log=lambda s: None)
    data = EvalData(val.bench, val.q_table, val.lib_table)
    without = recall_report(tmp_path / "full", data)
    assert "+ semantic filter" not in without["rows"]
    res = recall_report(tmp_path / "full", data, ablations={"no_dtw": tmp_path / "no_dtw"})
    rows = res["rows"]
    assert list(rows)[:5] == ["frozen features", "text only", "base encoder", "+ semantic filter", "one mining cycle"]
    assert rows["+ semantic filter"]["recall@1"] == rows["ablation no_dtw"]["recall@1"]
    qf = rows["base + query-time instruction filter"]
    assert 0.0 <= qf["relevant_kept"] <= 100.0
    assert qf["recall@10"] <= qf["relevant_kept"] + 1e-9  # a ranking after the filter cannot find a dropped item
    paths = write_report(res, tmp_path / "out" / "recall")
    assert [p.suffix for p in paths] == [".json", ".md", ".png"] and all(p.stat().st_size for p in paths)
    assert "keeps the relevant item" in paths[1].read_text()
    assert "needs the `no_dtw` ablation run" in write_report(without, tmp_path / "out" / "w")[1].read_text()


def test_frozen_cnns_are_cached_and_later_cycles_train_only_the_heads(toy, tmp_path):
    """freeze_cnn_after=1: cycle 2 leaves the cameras' CNNs as cycle 1 left them and moves the heads; embedding
    over the cached CNN outputs gives the vectors the images give; the cache is refused for CNNs still training."""
    from dataclasses import replace

    from models.retriever.checkpoint import load_checkpoint

    _, ds, table, val = toy
    emb = Embedder.create(RetrieverConfig.baby(), np.zeros(14), np.ones(14))
    with pytest.raises(RuntimeError, match="frozen"):
        emb.with_image_features(table)
    state = train_retriever(tmp_path, emb, ds, table, replace(CFG, freeze_cnn_after=1), val=val, log=lambda s: None)
    c1, c2 = state["cycles"]
    assert not c1["cnns_frozen"] and c2["cnns_frozen"]
    assert c2["loss_last_epoch"] < c2["loss_first_epoch"]  # the heads still learn
    w1, w2 = (load_checkpoint(tmp_path / f"cycle_{m}").model.state_dict() for m in (1, 2))
    cams = [k for k in w1 if k.startswith("cams.")]
    heads = [k for k in w1 if not k.startswith("cams.") and w1[k].is_floating_point()]
    assert cams and all(torch.equal(w1[k], w2[k]) for k in cams)
    assert any(not torch.equal(w1[k], w2[k]) for k in heads)
    frozen = load_checkpoint(tmp_path / "cycle_2")
    frozen.model.freeze_cnns()
    cached = frozen.with_image_features(table)
    assert cached.image_features.shape[0] == len(table) and table.image_features is None
    np.testing.assert_allclose(frozen.embed_table(cached), frozen.embed_table(table), atol=1e-5)
    with pytest.raises(ValueError, match="freeze_cnn_after"):
        replace(CFG, freeze_cnn_after=0)

"""Recall@K scoring: relevance is the DTW-best same-subtask library item; a query identical to a library item finds
it at rank 1; the semantic filter keeps tied instructions; the ε stop cycle is read from the run log."""

from __future__ import annotations

import numpy as np
import torch

from models.retriever.configuration_retriever import RetrieverConfig
from models.retriever.data import DemoSet
from models.retriever.embedder import Embedder
from models.retriever.evaluate import RecallBench, cosine_rank, filtered_rank, text_rank
from models.retriever.report import stop_cycle
from retriever_fixtures import toy_demos


def test_recall_of_identical_queries_and_filters():
    torch.set_num_threads(1)
    lib = toy_demos(range(3), "library")
    qs, ls = DemoSet.pair(lib, lib)  # every query has an identical library item (DTW 0)
    bench = RecallBench.build(qs, ls)
    assert (bench.relevant == np.arange(len(lib))).all() and np.allclose(bench.relevant_cost, 0)
    emb = Embedder.create(RetrieverConfig.baby(), np.zeros(14), np.ones(14))
    v = emb.embed_demos(lib)
    s = bench.score(cosine_rank(v, v, 10))
    assert s["recall@1"] == 100.0 and s["top1_same_subtask"] == 100.0 and s["queries"] == len(lib)
    text = np.eye(2, dtype=np.float32)[[0 if d.subtask_name == "reach_cube" else 1 for d in lib]]
    f = filtered_rank(v, v, text, text, 10, top=1)  # top-1 instruction level: the whole tied subtask stays in
    assert bench.score(f)["recall@1"] == 100.0
    t = text_rank(text, text, 10, np.random.default_rng(0))
    assert bench.score(t)["top1_same_subtask"] == 100.0 and bench.score(t)["recall@1"] < 100.0


def test_stop_cycle_reads_the_epsilon_rule():
    state = {"completed": 3, "cycles": [{"cycle": 1, "changed_next": 0.2}, {"cycle": 2, "changed_next": 0.03},
                                        {"cycle": 3, "changed_next": None}]}
    assert stop_cycle(state) == 2 and stop_cycle(state, epsilon=0.01) == 3
    assert stop_cycle({"completed": 7, "cycles": [{"cycle": i, "changed_next": 0.5} for i in range(1, 8)]}) == 5


def test_filter_keeps_says_how_often_the_instruction_filter_drops_the_relevant_item():
    from models.retriever.evaluate import filter_keeps

    # 6 library items: 3 say instruction A, 3 say instruction B (similar to A, cosine 0.8)
    a, b = np.array([1.0, 0.0]), np.array([0.8, 0.6])
    lib = np.stack([a, a, a, b, b, b]).astype(np.float32)
    q = np.stack([a, a]).astype(np.float32)  # both queries say A
    same = filter_keeps(q, lib, np.array([0, 2]), top=3)  # relevant items say A: inside the filter
    assert same == {"relevant_kept": 100.0, "relevant_same_instructions": 100.0}
    other = filter_keeps(q, lib, np.array([4, -1]), top=3)  # the motion matches an item that says B; no relevant
    assert other == {"relevant_kept": 0.0, "relevant_same_instructions": 0.0}  # the second query is not counted
    assert filter_keeps(q, lib, np.array([4, 1]), top=4)["relevant_kept"] == 100.0  # a wider filter reaches B

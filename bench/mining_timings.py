"""The wall time of one RD-Encoder mining cycle, for ``retrieval_bench.py`` (its ``mining_real`` /
``mining_scaled`` rows of ``results/retrieval_bench.json``).

With the real library of ``--data-dir`` (if given): embedding, semantic top-64, DTW and negatives of one
cycle on the real anchors; scaled: 140k anchors (real waypoints and labels tiled to 140k, synthetic embeddings),
the semantic top-64 by faiss IVF, DTW of 140k × 64 pairs, negatives; the encoder's embedding time at 140k is
extrapolated from its measured rate (items/s), not run — for a cycle that runs the cameras' CNNs, and for one after
``MiningConfig.freeze_cnn_after`` (the heads over CNN outputs cached once; ``cnn_cache_s`` is that one-off cost).
"""

from __future__ import annotations

import time

import numpy as np


def mining_real(data_dir: str) -> dict:
    """One cycle's embedding (CNNs run, then over cached CNN outputs), semantic top-64, DTW and negatives on the
    real library of ``data_dir``."""
    import torch

    from backend.library import Library, LibraryConfig
    from models.retriever.configuration_retriever import MiningConfig, RetrieverConfig
    from models.retriever.data import DemoSet
    from models.retriever.embedder import Embedder
    from models.retriever.mining import mine

    torch.set_num_threads(1)
    lib = Library(LibraryConfig(data_dir=data_dir))
    demos = lib.demos()
    emb = Embedder.create(RetrieverConfig(), np.zeros(14), np.ones(14))
    table = emb.table(demos)
    t = time.perf_counter()
    e = emb.embed_table(table)
    embed_s = time.perf_counter() - t
    emb.model.freeze_cnns()  # a cycle after MiningConfig.freeze_cnn_after: CNN outputs cached once, heads per cycle
    t = time.perf_counter()
    cached = emb.with_image_features(table)
    cache_s = time.perf_counter() - t
    t = time.perf_counter()
    e_frozen = emb.embed_table(cached)
    frozen_s = time.perf_counter() - t
    assert np.allclose(e_frozen, e, atol=1e-5), "cached CNN outputs must give the same vectors"
    ds = DemoSet(demos)
    mined = mine(e, ds, MiningConfig(), np.random.default_rng(0))
    return {"anchors": len(ds), "embed_s": embed_s, "embed_items_per_s": len(ds) / embed_s,
            "cnn_cache_s": cache_s, "embed_frozen_s": frozen_s, "embed_frozen_items_per_s": len(ds) / frozen_s,
            **mined.timings,
            "note": "the library's items stand in for anchors (same size and kind as retriever_train); training "
                    "time per cycle is in the train log (results/retriever_recall.json, run.cycles[].wall_s)"}


def mining_scaled(data_dir: str | None, e: np.ndarray, rng, embed_rate: float | None,
                  frozen_rate: float | None = None) -> dict:
    """One cycle's mining on ``len(e)`` anchors: ``e`` their (synthetic, unit) embeddings, the real library's
    waypoints and labels (the toy demos' without ``data_dir``) tiled to that many; embedding time extrapolated from
    ``embed_rate`` / ``frozen_rate`` [items/s]."""
    import faiss

    from models.retriever.configuration_retriever import MiningConfig
    from models.retriever.data import DemoSet
    from models.retriever.dtw import dtw_pairs
    from models.retriever.mining import phase_negatives

    if data_dir:
        from backend.library import Library, LibraryConfig

        base = DemoSet(Library(LibraryConfig(data_dir=data_dir)).demos())
    else:
        from tests.retriever_fixtures import toy_demos

        base = DemoSet(toy_demos(range(40), "retriever_train"))
    n, dim = e.shape
    idx = np.arange(n) % len(base)
    rep = np.arange(n) // len(base)
    ds = DemoSet.__new__(DemoSet)
    ds.waypoints = base.waypoints[idx]
    ds.episode = base.episode[idx] + rep * (base.episode.max() + 1)  # each copy is its own set of episodes
    ds.subtask, ds.phase, ds.task = base.subtask[idx], base.phase[idx], base.task[idx]
    cfg = MiningConfig()
    out = {"anchors": n}
    t = time.perf_counter()
    nlist = int(4 * np.sqrt(n))
    ivf = faiss.IndexIVFFlat(faiss.IndexFlatIP(dim), dim, nlist, faiss.METRIC_INNER_PRODUCT)
    ivf.train(e[rng.choice(n, min(n, 64 * nlist), replace=False)])
    ivf.add(e)
    ivf.nprobe = 8
    _, top = ivf.search(e, cfg.top_k + 8)  # a few spare for the same-episode items dropped next
    top[ds.episode[np.maximum(top, 0)] == ds.episode[:, None]] = -1
    top = np.array([r[r >= 0][:cfg.top_k] for r in top], dtype=object)
    cand = np.full((n, cfg.top_k), -1, np.int64)
    for i, r in enumerate(top):
        cand[i, :len(r)] = r
    out["semantic_top64_ivf_s"] = time.perf_counter() - t
    t = time.perf_counter()
    ia, jc = np.nonzero(cand >= 0)
    dtw_pairs(ds.waypoints, ds.waypoints, ia[:10], cand[ia[:10], jc[:10]])
    costs = np.full(cand.shape, np.inf)
    for s in range(0, len(ia), 1 << 20):
        a, j = ia[s:s + (1 << 20)], jc[s:s + (1 << 20)]
        costs[a, j] = dtw_pairs(ds.waypoints, ds.waypoints, a, cand[a, j])
    pos = cand[np.arange(n), np.argmin(costs, 1)]
    out["dtw_s"] = time.perf_counter() - t
    out["dtw_pairs"] = int(len(ia))
    t = time.perf_counter()
    phase_negatives(ds, pos, cfg.n_negatives, cfg.phase_gap, rng)
    out["negatives_s"] = time.perf_counter() - t
    out["mine_s"] = out["semantic_top64_ivf_s"] + out["dtw_s"] + out["negatives_s"]
    if embed_rate:
        out["embed_s_extrapolated"] = n / embed_rate
        out["cycle_without_training_s"] = out["mine_s"] + out["embed_s_extrapolated"]
    if frozen_rate:  # a cycle after freeze_cnn_after: the heads over cached CNN outputs
        out["embed_frozen_s_extrapolated"] = n / frozen_rate
        out["frozen_cycle_without_training_s"] = out["mine_s"] + out["embed_frozen_s_extrapolated"]
    return out

"""Top-3 retrieval latency at 10k / 140k / 1M vectors, exact and approximate, unfiltered and filtered by
(task, subtask) with the query's episode excluded (what the runtime asks), against faiss and LanceDB in the same
run on one thread; plus the wall time of one mining cycle at the real size and scaled to 140k anchors.

    PYTHONPATH=. nice -n 15 python3 bench/retrieval_bench.py [--sizes 10000 140000 1000000] [--data-dir DIR]

Vectors: synthetic, 256-d unit vectors drawn around 2000 random centres (retriever embeddings cluster by subtask and
phase; uniform random vectors would be the worst case for any inverted index, and one row times that case too).
Labels: centre c belongs to task c mod 10 and subtask (c div 10) mod 5, so each of the 50 (task, subtask) partitions
is a union of 40 clusters, not one; each row belongs to one of n/60 random episodes. Queries: 200 database vectors
with noise. ``--data-dir``: also the real library, embedded by the trained retriever (``--checkpoint``), each item a
query against the others (its own episode excluded), as ``RetrievalService`` asks.

Ours: ``backend.library.vector_index.VectorIndex`` (what ``Library.search`` reads): exact float32, partitioned by
(task, subtask), branch and bound over small k-means cells with certified bounds; its results are checked against
faiss ``IndexFlatIP`` (top-3 scores equal within 1e-5 on every query). Peers, unfiltered: faiss ``IndexFlatIP``,
one numpy BLAS product + argpartition (``flat_top3``) and LanceDB's own flat search. Filtered: faiss ``IndexFlatIP``
with an ``IDSelectorBatch`` of the allowed ids (built per query, as a caller must) and faiss per-partition
``IndexFlatIP`` indexes (the fair peer of a partitioned index: search k + the episode's rows, drop the excluded).
Approximate: faiss ``IndexIVFFlat`` (nlist = 4√N, k-means on a sample), nprobe the smallest of 1, 2, 4, … whose
recall@3 against the exact result reaches 0.95 on a separate set of tuning queries, then timed on the test queries.
Targets (issue 7): exact at 140k ≤ 2 ms and ≤ 1.2× faiss IndexFlatIP; approximate at 1M ≤ 20 ms with
recall@3 ≥ 0.95.

Mining cycle: the wall time of one, at the real size and scaled to 140k anchors (``mining_timings.py``).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import numpy as np

from mining_timings import mining_real, mining_scaled  # a sibling: bench/ is on sys.path when run as a script

DIM, K = 256, 3
ROWS_PER_EPISODE = 60


def clustered(n: int, rng, centres: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    lab = rng.integers(0, len(centres), n)
    x = centres[lab] + 0.35 * rng.standard_normal((n, DIM), dtype=np.float32) / np.sqrt(DIM)
    return (x / np.linalg.norm(x, axis=1, keepdims=True)).astype(np.float32), lab


def flat_top3(v: np.ndarray, q: np.ndarray) -> np.ndarray:
    s = v @ q
    top = np.argpartition(-s, K)[:K]
    return top[np.argsort(-s[top])]


def timed(fn, queries) -> tuple[float, list]:
    """Median latency [ms] of one query, and the results."""
    out, ts = [], []
    for q in queries:
        t = time.perf_counter()
        out.append(fn(q))
        ts.append(time.perf_counter() - t)
    return 1e3 * float(np.median(ts)), out


def recall(res: list, ref: list) -> float:
    return float(np.mean([len(set(map(int, a)) & set(map(int, b))) / K for a, b in zip(res, ref)]))


def same_scores(v: np.ndarray, qs, res: list, ref: list) -> float:
    """Share of queries whose top-3 scores (recomputed in float64) equal the reference's within 1e-5: exactness
    that does not count a tie broken the other way as a miss."""
    ok = [len(a) == len(b) and np.allclose(np.sort(v[list(a)].astype(np.float64) @ q)[::-1],
                                           np.sort(v[list(b)].astype(np.float64) @ q)[::-1], atol=1e-5)
          for q, a, b in zip(qs, res, ref)]
    return float(np.mean(ok))


def build_ours(v, task, subtask, episode):
    from backend.library.vector_index import VectorIndex

    index = VectorIndex(v.shape[1])
    t = time.perf_counter()
    index.add(v, list(zip(task.tolist(), subtask.tolist())), episode.tolist(), ["library"] * len(v),
              ["expert"] * len(v), list(range(len(v))))
    return index, time.perf_counter() - t


def ours_fn(index, **filters):
    def fn(q):
        return [r for r, _ in index.search(q, K, **filters)]
    return fn


def bench_filtered(v, index, full, test, pick, task, subtask, episode) -> dict:
    """Top-3 of the query's (task, subtask) partition, its own episode excluded: ours, faiss IDSelectorBatch on
    the whole flat index, faiss per-partition flat indexes."""
    import faiss

    key = task * 1000 + subtask
    parts = {}
    for kk in np.unique(key[pick]):
        ids = np.nonzero(key == kk)[0]
        flat = faiss.IndexFlatIP(DIM)
        flat.add(v[ids])
        parts[int(kk)] = (ids, flat)
    qi = list(zip(test, pick))
    cells, out = [], {}

    def ours(a):
        q, i = a
        r = [x for x, _ in index.search(q, K, task=int(task[i]), subtask=int(subtask[i]),
                                        exclude_episode=int(episode[i]))]
        cells.append(index.last_cells_read)
        return r

    def sel(a):
        q, i = a
        ids = parts[int(key[i])][0]
        allowed = ids[episode[ids] != episode[i]]
        params = faiss.SearchParameters(sel=faiss.IDSelectorBatch(allowed.astype(np.int64)))
        return full.search(q[None], K, params=params)[1][0]

    def per_part(a):
        q, i = a
        ids, flat = parts[int(key[i])]
        n_ep = int((episode[ids] == episode[i]).sum())
        got = ids[flat.search(q[None], K + n_ep)[1][0]]
        return got[episode[got] != episode[i]][:K]

    for a in qi[:5]:
        ours(a), sel(a), per_part(a)
    cells.clear()
    out["ours_filtered_ms"], res = timed(ours, qi)
    out["ours_filtered_cells_read_median"] = float(np.median(cells))
    out["faiss_idselector_ms"], ref = timed(sel, qi)
    out["faiss_per_partition_ms"], ref2 = timed(per_part, qi)
    out["filtered_rows_median"] = float(np.median([len(parts[int(key[i])][0]) for i in pick]))
    out["ours_filtered_vs_faiss_best"] = out["ours_filtered_ms"] / min(out["faiss_idselector_ms"],
                                                                       out["faiss_per_partition_ms"])
    out["ours_filtered_same_scores_as_faiss"] = same_scores(v, test, res, ref)
    out["faiss_per_partition_same_scores"] = same_scores(v, test, ref2, ref)
    return out


def bench_size(n: int, rng, centres, lance_max: int, uniform: bool = False) -> dict:
    import faiss

    if uniform:
        v = rng.standard_normal((n, DIM), dtype=np.float32)
        v /= np.linalg.norm(v, axis=1, keepdims=True)
        lab = rng.integers(0, len(centres), n)
    else:
        v, lab = clustered(n, rng, centres)
    task, subtask = lab % 10, (lab // 10) % 5
    episode = rng.integers(0, max(1, n // ROWS_PER_EPISODE), n)
    pick = rng.integers(0, n, 400)
    qs = v[pick] + 0.2 * rng.standard_normal((400, DIM), dtype=np.float32) / np.sqrt(DIM)
    qs = (qs / np.linalg.norm(qs, axis=1, keepdims=True)).astype(np.float32)
    tune, test, test_pick = qs[:200], qs[200:], pick[200:]
    row = {"n": n, "vectors": "uniform random (worst case)" if uniform else "clustered"}
    index, row["ours_build_s"] = build_ours(v, task, subtask, episode)
    row["ours_cells"] = len(index.cells)
    flat = faiss.IndexFlatIP(DIM)
    flat.add(v)
    for q in test[:5]:
        flat_top3(v, q), index.search(q, K), flat.search(q[None], K)
    row["faiss_flat_ms"], fres = timed(lambda q: flat.search(q[None], K)[1][0], test)
    cells = []

    def ours(q):
        r = [x for x, _ in index.search(q, K)]
        cells.append(index.last_cells_read)
        return r

    row["ours_exact_ms"], ores = timed(ours, test)
    row["ours_cells_read_median"] = float(np.median(cells))
    row["exact_vs_faiss"] = row["ours_exact_ms"] / row["faiss_flat_ms"]
    row["ours_same_scores_as_faiss"] = same_scores(v, test, ores, fres)
    row["numpy_flat_ms"], nres = timed(lambda q: flat_top3(v, q), test)
    row["numpy_flat_same_scores"] = same_scores(v, test, nres, fres)
    if n <= lance_max and not uniform:
        import lancedb
        import pyarrow as pa

        with tempfile.TemporaryDirectory() as d:
            db = lancedb.connect(d)
            t = db.create_table("v", pa.table({"id": np.arange(n), "vector": pa.FixedSizeListArray.from_arrays(
                pa.array(v.reshape(-1)), DIM)}))
            fn = lambda q: t.search(q, vector_column_name="vector").metric("dot").limit(K).select(["id"]).to_arrow()[  # noqa: E731
                "id"].to_numpy()
            for q in test[:3]:
                fn(q)
            row["lancedb_flat_ms"], lres = timed(fn, test[:50])
            row["lancedb_flat_same_scores"] = same_scores(v, test[:50], lres, fres[:50])
    row.update(bench_filtered(v, index, flat, test, test_pick, task, subtask, episode))
    del index
    if uniform:
        return row
    nlist = int(4 * np.sqrt(n))
    quant = faiss.IndexFlatIP(DIM)
    ivf = faiss.IndexIVFFlat(quant, DIM, nlist, faiss.METRIC_INNER_PRODUCT)
    t0 = time.perf_counter()
    ivf.train(v[rng.choice(n, min(n, 40 * nlist), replace=False)])
    ivf.add(v)
    row["ivf_build_s"] = time.perf_counter() - t0
    ref_tune = [flat.search(q[None], K)[1][0] for q in tune]
    nprobe = 1
    while nprobe < nlist:
        ivf.nprobe = nprobe
        if recall([ivf.search(q[None], K)[1][0] for q in tune], ref_tune) >= 0.95:
            break
        nprobe *= 2
    ivf.nprobe = nprobe
    row.update({"ivf_nlist": nlist, "ivf_nprobe": nprobe})
    row["ivf_ms"], ires = timed(lambda q: ivf.search(q[None], K)[1][0], test)
    row["ivf_recall@3"] = recall(ires, fres)
    return row


def bench_real(data_dir: str, checkpoint: str) -> dict:
    """The real library embedded by the trained retriever: every 10th item queries the others, its own episode
    excluded, unfiltered and within its (task, subtask) — ours against faiss on the same vectors."""
    import faiss
    import torch

    from backend.library import Library, LibraryConfig
    from models.retriever.checkpoint import load_checkpoint

    torch.set_num_threads(1)
    demos = Library(LibraryConfig(data_dir=data_dir)).demos()
    emb = load_checkpoint(checkpoint)
    v = emb.embed_table(emb.table(demos)).astype(np.float32)
    codes = {}
    ep = np.array([codes.setdefault(d.episode_id, len(codes)) for d in demos])
    keys = {}
    key = np.array([keys.setdefault((d.task, d.subtask_name), len(keys)) for d in demos])
    from backend.library.vector_index import VectorIndex

    index = VectorIndex(DIM)
    t = time.perf_counter()
    index.add(v, [(int(k), 0) for k in key], ep.tolist(), ["library"] * len(v), ["expert"] * len(v),
              list(range(len(v))))
    build_s = time.perf_counter() - t
    flat = faiss.IndexFlatIP(DIM)
    flat.add(v)
    picks = np.arange(0, len(v), 10)
    out = {"n": len(v), "checkpoint": checkpoint, "queries": len(picks), "ours_build_s": build_s,
           "ours_cells": len(index.cells)}
    for name, filt in (("exclude_episode", False), ("task_subtask_exclude_episode", True)):
        def ours(i):
            r = [x for x, _ in index.search(v[i], K, task=int(key[i]) if filt else None,
                                            subtask=0 if filt else None, exclude_episode=int(ep[i]))]
            return r

        def peer(i):
            allowed = np.nonzero((ep != ep[i]) & ((key == key[i]) if filt else True))[0]
            return flat.search(v[i][None], K, params=faiss.SearchParameters(
                sel=faiss.IDSelectorBatch(allowed.astype(np.int64))))[1][0]

        out[f"{name}_ours_ms"], a = timed(ours, picks)
        out[f"{name}_faiss_idselector_ms"], b = timed(peer, picks)
        out[f"{name}_same_scores"] = same_scores(v, v[picks], a, b)
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=int, nargs="*", default=[10_000, 140_000, 1_000_000])
    ap.add_argument("--lance-max", type=int, default=1_000_000, help="largest size LanceDB is timed at")
    ap.add_argument("--data-dir", help="a built library for the real-size rows and mining cycle")
    ap.add_argument("--checkpoint", help="the retriever that embeds the real library (default: <data dir>/retriever/"
                                         "full/cycle_1, the run's full checkpoint)")
    ap.add_argument("--uniform", type=int, default=140_000, help="size of the uniform-random worst case (0: skip)")
    ap.add_argument("--no-mining", action="store_true", help="skip the mining-cycle timings")
    ap.add_argument("--scaled-anchors", type=int, default=140_000)
    ap.add_argument("--out", default="results/retrieval_bench.json")
    args = ap.parse_args()
    import faiss

    from app.commands.provenance import write_result

    faiss.omp_set_num_threads(1)
    load0 = os.getloadavg()[0]
    rng = np.random.default_rng(0)
    centres = rng.standard_normal((2000, DIM)).astype(np.float32)
    centres /= np.linalg.norm(centres, axis=1, keepdims=True)
    rows = []
    for n in args.sizes:
        r = bench_size(n, rng, centres, args.lance_max)
        rows.append(r)
        print({k: round(v, 4) if isinstance(v, float) else v for k, v in r.items()}, flush=True)
    if args.uniform:
        r = bench_size(args.uniform, rng, centres, 0, uniform=True)
        rows.append(r)
        print({k: round(v, 4) if isinstance(v, float) else v for k, v in r.items()}, flush=True)
    real_rows = None
    if args.data_dir:
        ck = args.checkpoint or os.path.join(args.data_dir, "retriever", "full", "cycle_1")
        real_rows = bench_real(args.data_dir, ck)
        print("real library:", {k: round(v, 4) if isinstance(v, float) else v for k, v in real_rows.items()},
              flush=True)
    real = mining_real(args.data_dir) if args.data_dir and not args.no_mining else None
    if real:
        print("mining (real size):", {k: round(v, 3) if isinstance(v, float) else v for k, v in real.items()})
    scaled = None
    if not args.no_mining:
        scaled = mining_scaled(args.data_dir, clustered(args.scaled_anchors, rng, centres)[0], rng,
                               real["embed_items_per_s"] if real else None,
                               real["embed_frozen_items_per_s"] if real else None)
        print("mining (scaled):", {k: round(v, 3) if isinstance(v, float) else v for k, v in scaled.items()})
    by_n = {r["n"]: r for r in rows if r["vectors"] == "clustered"}
    targets = {}
    if 140_000 in by_n:
        r = by_n[140_000]
        targets["exact_140k_le_2ms"] = r["ours_exact_ms"] <= 2.0 and r["ours_same_scores_as_faiss"] == 1.0
        targets["exact_140k_le_1.2x_faiss"] = r["exact_vs_faiss"] <= 1.2
        targets["exact_140k_filtered_le_2ms"] = r["ours_filtered_ms"] <= 2.0
        targets["exact_140k_filtered_le_1.2x_faiss_best"] = r["ours_filtered_vs_faiss_best"] <= 1.2
    if 1_000_000 in by_n:
        r = by_n[1_000_000]
        targets["approx_1M_le_20ms_recall_ge_0.95"] = r["ivf_ms"] <= 20.0 and r["ivf_recall@3"] >= 0.95
        targets["exact_1M_le_20ms"] = r["ours_exact_ms"] <= 20.0 and r["ours_same_scores_as_faiss"] == 1.0
    if scaled:
        targets["mining_140k_le_60s"] = scaled.get("cycle_without_training_s", scaled["mine_s"]) <= 60.0
        if "frozen_cycle_without_training_s" in scaled:
            targets["mining_140k_frozen_cnn_cycle_le_60s"] = scaled["frozen_cycle_without_training_s"] <= 60.0
    write_result(args.out, {"dim": DIM, "k": K, "threads": 1, "rows": rows, "real_library": real_rows,
                            "mining_real": real, "mining_scaled": scaled, "targets_met": targets,
                            "versions": {"faiss": faiss.__version__}, "load_avg_1m_start": load0,
                            "load_avg_1m": os.getloadavg()[0]})
    print("targets:", targets)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

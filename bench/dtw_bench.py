"""DTW per pair: our numba kernel (models/retriever/dtw.py) vs dtaidistance 2.5.1's C ``dtw_ndim.distance_fast`` on
identical inputs, one thread, same run. Target: ≥ 3× faster per pair, equal within 1e-6.

    PYTHONPATH=. python3 bench/dtw_bench.py [--pairs 20000] [--out results/dtw_bench.json]

Inputs: random two-arm waypoint sequences (k, 2, 3) at k = 8 (our micro-demos: 8 steps) and k = 25 (the paper's
horizon). Both compute the same quantity: our kernel in its dtaidistance-compatible metric ``sqeuclidean``
(squared Euclidean of the 6-D points accumulated, square root at the end) against ``distance_fast`` on the same
(k, 6) arrays. The paper's metric (mean over arms of the Euclidean distance) runs through the same loops and is
timed too. Peers: ``distance_fast`` called once per pair (the named peer), and ``distance_matrix_fast`` over a block
(dtaidistance's own batched path, parallel off) for completeness.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np



def best_of(fn, repeat=5):
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t)
    return min(ts), out


def bench(k: int, pairs: int, rng) -> dict:
    from dtaidistance import dtw_ndim

    from models.retriever.dtw import dtw_pairs

    x = rng.random((pairs, k, 2, 3))
    y = rng.random((pairs, k, 2, 3))
    idx = np.arange(pairs)
    x6, y6 = [a.reshape(k, 6).astype(np.double) for a in x], [b.reshape(k, 6).astype(np.double) for b in y]
    dtw_pairs(x[:2], y[:2], idx[:2], idx[:2], "sqeuclidean")  # compile (cached on disk after the first run)
    t_ours, ours = best_of(lambda: dtw_pairs(x, y, idx, idx, "sqeuclidean"))
    t_paper, _ = best_of(lambda: dtw_pairs(x, y, idx, idx, "paper"))
    t_dtai, ref = best_of(lambda: np.array([dtw_ndim.distance_fast(a, b) for a, b in zip(x6, y6)]), repeat=3)
    # dtaidistance's batched path: one series set against another in a block of the distance matrix
    n_blk = int(np.sqrt(pairs))
    s = np.concatenate([np.stack(x6[:n_blk]), np.stack(y6[:n_blk])]).astype(np.double)
    t_mat, mat = best_of(lambda: dtw_ndim.distance_matrix_fast(s, block=((0, n_blk), (n_blk, 2 * n_blk)),
                                                               parallel=False, compact=False), repeat=3)
    ia, ib = np.repeat(np.arange(n_blk), n_blk), np.tile(np.arange(n_blk), n_blk)
    xb, yb = np.stack(x[:n_blk]), np.stack(y[:n_blk])
    t_blk, ours_blk = best_of(lambda: dtw_pairs(xb, yb, ia, ib, "sqeuclidean"))
    max_diff = float(np.max(np.abs(ours - ref)))
    max_diff_blk = float(np.max(np.abs(ours_blk.reshape(n_blk, n_blk) - mat[:n_blk, n_blk:])))
    per = lambda t, n: 1e6 * t / n  # noqa: E731  [µs per pair]
    return {
        "k": k, "pairs": pairs,
        "ours_us_per_pair": per(t_ours, pairs), "ours_paper_metric_us_per_pair": per(t_paper, pairs),
        "dtaidistance_distance_fast_us_per_pair": per(t_dtai, pairs),
        "speedup_vs_distance_fast": t_dtai / t_ours,
        "block_pairs": n_blk * n_blk, "ours_block_us_per_pair": per(t_blk, n_blk * n_blk),
        "dtaidistance_matrix_fast_us_per_pair": per(t_mat, n_blk * n_blk),
        "speedup_vs_distance_matrix_fast": t_mat / t_blk,
        "max_abs_diff": max_diff, "max_abs_diff_block": max_diff_blk, "equal_within_1e-6": max(max_diff,
                                                                                                 max_diff_blk) < 1e-6,
    }


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--pairs", type=int, default=20000)
    ap.add_argument("--out", default="results/dtw_bench.json")
    args = ap.parse_args()
    import dtaidistance
    import numba

    from app.commands.provenance import write_result

    rng = np.random.default_rng(0)
    rows = [bench(k, args.pairs, rng) for k in (8, 25)]
    for r in rows:
        print(f"k={r['k']:>2}: ours {r['ours_us_per_pair']:.2f} µs/pair (paper metric {r['ours_paper_metric_us_per_pair']:.2f}), "
              f"distance_fast {r['dtaidistance_distance_fast_us_per_pair']:.2f} → {r['speedup_vs_distance_fast']:.1f}x; "
              f"block: ours {r['ours_block_us_per_pair']:.2f} vs matrix_fast {r['dtaidistance_matrix_fast_us_per_pair']:.2f} "
              f"→ {r['speedup_vs_distance_matrix_fast']:.1f}x; max |diff| {max(r['max_abs_diff'], r['max_abs_diff_block']):.1e}")
    res = {"rows": rows, "target": {"speedup_vs_distance_fast": 3.0, "max_abs_diff": 1e-6},
           "meets_target": all(r["speedup_vs_distance_fast"] >= 3.0 and r["equal_within_1e-6"] for r in rows),
           "versions": {"dtaidistance": dtaidistance.__version__, "numba": numba.__version__},
           "threads": 1, "load_avg_1m": os.getloadavg()[0]}
    write_result(args.out, res)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

"""Dynamic time warping between micro-demos' gripper waypoints, in a numba kernel batched over candidate pairs.

    cost = dtw(a, b)                                   # a, b: (k, arms, 3) normalised waypoints
    costs = dtw_to_many(a, cands)                      # cands: (N, k, arms, 3) → (N,)
    costs = dtw_pairs(X, Y, ia, ib)                    # DTW(X[ia[p]], Y[ib[p]]) for every p, one compiled loop

The paper's mining cost (§Spatiotemporal Retrieval Alignment) is DTW(a, e) = min over warping paths W of
Σ_{(u,v)∈W} δ(a_u, e_v), with δ the mean over the arms of the Euclidean distance between the two waypoints
(``metric="paper"``). The warping steps are the classic three, (1,0), (0,1), (1,1), from (0,0) to (k−1, k−1), no
window. (STRAP's sub-trajectory retrieval uses *subsequence* DTW with a free start and steps (1,1), (1,2), because it
matches a short query inside whole offline trajectories; our micro-demos are already cut to the same k steps, so
the full-alignment DTW above is the right one.)

Comparing with dtaidistance. ``dtaidistance.dtw_ndim.distance_fast(s1, s2)`` accumulates the *squared* Euclidean
distance of the flattened d-dim points and returns the square root of the total (``inner_dist="squared euclidean"``,
its default), or accumulates the plain Euclidean distance (``inner_dist="euclidean"``). Neither is the paper's δ for two
arms (a mean of two Euclidean norms is no norm of the 6-D difference), so the kernel has two further metrics that
compute exactly dtaidistance's quantities on the same inputs:

- ``metric="sqeuclidean"``: δ = Σ_dims (a − b)², result sqrt(total) — equals ``distance_fast(a.reshape(k, -1),
  b.reshape(k, -1))`` on the same 6-D points;
- ``metric="euclidean"``: δ = ‖a − b‖ over the flattened dims, no root at the end — equals ``distance_fast(...,
  inner_dist="euclidean")``; for a single arm (k, 1, 3) it is also exactly the paper's δ.

The tests and ``bench/dtw_bench.py`` compare on both; all three metrics run through one kernel, so the same loops
that are checked against dtaidistance compute the paper's cost.
"""

from __future__ import annotations

import numba
import numpy as np

METRICS = {"paper": 0, "sqeuclidean": 1, "euclidean": 2}


@numba.njit(cache=True, fastmath=True, nogil=True)
def _row_costs(x, pa, i, y, pb, arms, dims, mode, out):
    """δ between point i of sequence ``x[pa]`` and every point j of ``y[pb]`` → out[j]; x, y: (N, k, arms·dims)."""
    m = y.shape[1]
    for j in range(m):
        if mode == 0:  # mean over arms of the Euclidean distance
            s = 0.0
            for r in range(arms):
                q = 0.0
                for c in range(dims):
                    d = x[pa, i, r * dims + c] - y[pb, j, r * dims + c]
                    q += d * d
                s += np.sqrt(q)
            out[j] = s / arms
        else:
            q = 0.0
            for c in range(arms * dims):
                d = x[pa, i, c] - y[pb, j, c]
                q += d * d
            out[j] = q if mode == 1 else np.sqrt(q)


@numba.njit(cache=True, nogil=True)
def _dtw_pairs(x, y, ia, ib, arms, dims, mode):
    """DTW of every pair (x[ia[p]], y[ib[p]]) with a single rolling row of the accumulated-cost matrix."""
    n, m = x.shape[1], y.shape[1]
    out = np.empty(ia.shape[0], np.float64)
    row = np.empty(m + 1, np.float64)
    cost = np.empty(m, np.float64)
    inf = np.inf
    for p in range(ia.shape[0]):
        pa, pb = ia[p], ib[p]
        row[0] = 0.0
        for j in range(1, m + 1):
            row[j] = inf
        for i in range(n):
            _row_costs(x, pa, i, y, pb, arms, dims, mode, cost)
            diag = row[0]  # D[i, 0] of the previous row
            left = inf  # D[i + 1, 0]
            row[0] = inf
            for j in range(m):
                up = row[j + 1]  # D[i, j + 1]
                best = diag if diag < up else up
                best = best if best < left else left
                diag = up
                left = cost[j] + best
                row[j + 1] = left
        out[p] = np.sqrt(row[m]) if mode == 1 else row[m]
    return out


def _as_waypoints(arr, name: str) -> np.ndarray:
    a = np.ascontiguousarray(arr, dtype=np.float64)
    if a.ndim == 2:  # (k, d) plain sequences: one "arm" of d dims
        a = a[:, None, :]
    if a.ndim != 3:
        raise ValueError(f"{name}: expected (k, arms, 3) or (k, d), got shape {np.shape(arr)}")
    return a


def _mode(metric: str) -> int:
    if metric not in METRICS:
        raise ValueError(f"metric must be one of {sorted(METRICS)}, got {metric!r}")
    return METRICS[metric]


def dtw_pairs(x: np.ndarray, y: np.ndarray, ia, ib, metric: str = "paper") -> np.ndarray:
    """DTW(x[ia[p]], y[ib[p]]) for every p. x: (Nx, k, arms, 3), y: (Ny, k', arms, 3) → (P,) float64."""
    x = np.ascontiguousarray(x, dtype=np.float64)
    y = np.ascontiguousarray(y, dtype=np.float64)
    if x.ndim != 4 or y.ndim != 4 or x.shape[2:] != y.shape[2:]:
        raise ValueError(f"x and y must be (N, k, arms, dims) with the same arms and dims, got {x.shape}, {y.shape}")
    ia = np.ascontiguousarray(ia, dtype=np.int64)
    ib = np.ascontiguousarray(ib, dtype=np.int64)
    if ia.shape != ib.shape or ia.ndim != 1:
        raise ValueError("ia and ib must be 1-D index arrays of the same length")
    if len(ia) and (ia.min() < 0 or ia.max() >= len(x) or ib.min() < 0 or ib.max() >= len(y)):
        raise IndexError("pair index out of range")
    arms, dims = x.shape[2], x.shape[3]
    return _dtw_pairs(x.reshape(len(x), x.shape[1], arms * dims), y.reshape(len(y), y.shape[1], arms * dims), ia, ib,
                      arms, dims, _mode(metric))


def dtw_to_many(a: np.ndarray, cands: np.ndarray, metric: str = "paper") -> np.ndarray:
    """DTW of one sequence ``a`` (k, arms, 3) against every candidate of ``cands`` (N, k', arms, 3) → (N,)."""
    a = _as_waypoints(a, "a")
    cands = np.ascontiguousarray(cands, dtype=np.float64)
    if cands.ndim == 3:
        cands = cands[:, :, None, :]
    n = len(cands)
    return dtw_pairs(a[None], cands, np.zeros(n, np.int64), np.arange(n), metric)


def dtw(a: np.ndarray, b: np.ndarray, metric: str = "paper") -> float:
    """DTW cost of two sequences (k, arms, 3) (or (k, d))."""
    a, b = _as_waypoints(a, "a"), _as_waypoints(b, "b")
    return float(dtw_pairs(a[None], b[None], np.zeros(1, np.int64), np.zeros(1, np.int64), metric)[0])


__all__ = ["METRICS", "dtw", "dtw_pairs", "dtw_to_many"]

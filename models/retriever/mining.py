"""Mining cycle m with the current encoder f^(m): positives by semantic hard-filter + DTW, phase-misaligned negatives.

    mined = mine(embeddings, train_set, MiningConfig(), rng)      # embeddings: (N, dim) of the anchors' set
    mined.positive[i]      # index of anchor i's P+ (−1: none), mined.negatives[i]  # (15,) indices, −1 padded
    changed = fraction_changed(previous.positive, mined.positive)

Every item of the retriever_train set is an anchor and every other-episode item a candidate:

1. **Semantic hard-filter**: the ``top_k`` (64) candidates of highest cosine under f^(m), from other episodes only
   (a window of the same episode overlapping the anchor would be a trivial positive).
2. **Positive P+** = the DTW-minimal one of those 64 (``dtw.py``: δ = mean over the two arms of the Euclidean
   distance between normalised gripper waypoints). Ablations: ``no_dtw`` — P+ is the top-1 by cosine;
   ``no_semantic_filter`` — P+ is the DTW-minimal item of the whole same-task pool (other episodes).
3. **Negatives N−: phase-misaligned candidates of the same semantic subtask.** Precisely: items with the anchor's
   ``subtask_name`` (the semantic subtask, shared across tasks, e.g. ``open_drawer``), from other episodes, whose
   phase within that subtask differs from the anchor's by at least ``phase_gap`` (0.3), never P+ itself. 15 of them
   are sampled uniformly (as the paper samples them). Why this definition: they share the anchor's text and
   scene, so the encoder cannot separate them by instruction or objects alone — only by *where in the motion* the
   robot is (gripper pose, opening, what the wrist cameras see), which is exactly what retrieval must get right;
   and the gap keeps every negative at least about a window's worth of motion away from the anchor, so none is a
   near-duplicate of a good positive. Where fewer than 15 such items exist, the rest are filled with the
   remaining same-subtask items farthest in phase, and any slot still empty is masked out of the loss.

Everything is vectorised over anchors in chunks, so the same code runs on the 140k-anchor scaled benchmark.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from models.retriever.configuration_retriever import MiningConfig
from models.retriever.data import DemoSet
from models.retriever.dtw import dtw_pairs

CHUNK = 1024  # anchors per block of the similarity matrix


@dataclass
class Mined:
    positive: np.ndarray  # (N,) int64, −1 where an anchor has no candidate
    positive_cost: np.ndarray  # (N,) DTW cost of the positive (nan under no_dtw)
    negatives: np.ndarray  # (N, n_negatives) int64, −1 = empty slot
    timings: dict = field(default_factory=dict)  # [s] per step
    info: dict = field(default_factory=dict)  # counts worth logging (e.g. hard negatives per anchor)

    @property
    def usable(self) -> np.ndarray:
        """Anchors with a positive and at least one negative."""
        return (self.positive >= 0) & (self.negatives >= 0).any(1)


def semantic_topk(emb: np.ndarray, episode: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """(N, k) indices of each row's k most cosine-similar rows from other episodes (−1 padded), and their scores."""
    n = len(emb)
    k_eff = min(k, n)
    idx = np.full((n, k), -1, np.int64)
    score = np.full((n, k), -np.inf, np.float32)
    for s in range(0, n, CHUNK):
        rows = np.arange(s, min(s + CHUNK, n))
        sims = emb[rows] @ emb.T  # (c, N)
        sims[episode[rows][:, None] == episode[None, :]] = -np.inf
        top = np.argpartition(-sims, k_eff - 1, axis=1)[:, :k_eff]
        ts = np.take_along_axis(sims, top, 1)
        order = np.argsort(-ts, axis=1, kind="stable")
        top, ts = np.take_along_axis(top, order, 1), np.take_along_axis(ts, order, 1)
        top[~np.isfinite(ts)] = -1
        idx[rows, :k_eff], score[rows, :k_eff] = top, ts
    return idx, score


def dtw_argmin(ds: DemoSet, cand: np.ndarray, anchors: np.ndarray | None = None,
               batch: int = 1 << 16, all_costs: bool = False):
    """For each row i of ``cand`` (n, C) (−1 padded): the candidate of least DTW to anchor ``anchors[i]`` (default:
    item i), and that cost (inf and −1 where a row has no candidate); ``all_costs``: also the (n, C) costs."""
    n, c = cand.shape
    anchors = np.arange(n) if anchors is None else np.asarray(anchors, np.int64)
    costs = np.full((n, c), np.inf)
    ia, jc = np.nonzero(cand >= 0)
    for s in range(0, len(ia), batch):
        a, j = ia[s:s + batch], jc[s:s + batch]
        costs[a, j] = dtw_pairs(ds.waypoints, ds.waypoints, anchors[a], cand[a, j])
    best = np.argmin(costs, axis=1)
    cost = costs[np.arange(n), best]
    pos = np.where(np.isfinite(cost), cand[np.arange(n), best], -1)
    return (pos, cost, costs) if all_costs else (pos, cost)


def hard_negatives(ds: DemoSet, cand: np.ndarray, costs: np.ndarray, positive: np.ndarray, cost: np.ndarray,
                   n_neg: int, ratio: float) -> np.ndarray:
    """(N, n_neg) negatives the current encoder confuses (−1 padded): of each anchor's semantic top-k ``cand``
    (ranked by cosine, best first) with their DTW ``costs``, the items of the anchor's subtask whose cost is at
    least ``ratio`` × the positive's, in cosine order. Why: the phase-misaligned sample is easy once the encoder
    reads the phase from proprio; what keeps Recall@1 down are same-subtask, same-looking windows whose motion
    differs (the cube elsewhere). The ratio keeps near-equal motions out (they would be false negatives)."""
    n = len(cand)
    ok = (cand >= 0) & (cand != positive[:, None]) & np.isfinite(costs)
    ok &= ds.subtask[np.maximum(cand, 0)] == ds.subtask[:n, None]  # row i is anchor i
    ok &= costs >= ratio * np.where(positive >= 0, cost, np.inf)[:, None]
    rank = np.argsort(~ok, axis=1, kind="stable")[:, :n_neg]  # kept entries first, in cosine order
    out = np.where(np.take_along_axis(ok, rank, 1), np.take_along_axis(cand, rank, 1), -1)
    if out.shape[1] < n_neg:
        out = np.concatenate([out, np.full((n, n_neg - out.shape[1]), -1, np.int64)], 1)
    return out


def merge_negatives(first: np.ndarray, fill: np.ndarray) -> np.ndarray:
    """Per row, the valid entries of ``first``, then those of ``fill`` not already taken, to the same width."""
    n_neg = first.shape[1]
    both = np.concatenate([first, fill], 1)
    valid = both >= 0
    valid[:, n_neg:] &= ~(fill[:, :, None] == first[:, None, :]).any(2)
    rank = np.argsort(~valid, axis=1, kind="stable")[:, :n_neg]
    return np.where(np.take_along_axis(valid, rank, 1), np.take_along_axis(both, rank, 1), -1)


def dtw_argmin_same_task(ds: DemoSet, batch: int = 1 << 16) -> tuple[np.ndarray, np.ndarray]:
    """Ablation without the semantic filter: the DTW-minimal other-episode item of the anchor's whole task."""
    pos = np.full(len(ds), -1, np.int64)
    cost = np.full(len(ds), np.inf)
    for t in np.unique(ds.task):
        members = np.nonzero(ds.task == t)[0]
        for s in range(0, len(members), CHUNK):
            rows = members[s:s + CHUNK]
            cand = np.broadcast_to(members, (len(rows), len(members))).copy()
            cand[ds.episode[rows][:, None] == ds.episode[cand]] = -1
            pos[rows], cost[rows] = dtw_argmin(ds, cand, rows, batch)
    return pos, cost


def _dense_negatives(ds: DemoSet, rows: np.ndarray, members: np.ndarray, positive: np.ndarray, n_neg: int,
                     gap: float, rng: np.random.Generator) -> np.ndarray:
    """Negatives of ``rows`` from ``members`` (its subtask) by scoring every pair: the uniform sample of the
    misaligned ones first (random keys in [0, 1)), then the rest by phase distance (keys in (1, 2])."""
    ok = ds.episode[rows][:, None] != ds.episode[members][None, :]  # (c, M) other episodes
    ok &= members[None, :] != positive[rows][:, None]
    dphase = np.abs(ds.phase[rows][:, None] - ds.phase[members][None, :])
    key = np.where(ok & (dphase >= gap), rng.random(ok.shape), np.where(ok, 2.0 - dphase, np.inf))
    m = min(n_neg, len(members))
    out = np.full((len(rows), n_neg), -1, np.int64)
    pick = np.argpartition(key, m - 1, axis=1)[:, :m]
    kp = np.take_along_axis(key, pick, 1)
    order = np.argsort(kp, axis=1, kind="stable")
    pick, kp = np.take_along_axis(pick, order, 1), np.take_along_axis(kp, order, 1)
    out[:, :m] = np.where(np.isfinite(kp), members[pick], -1)
    return out


def _first_valid(cand: np.ndarray, valid: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Per row, the first ``n`` valid entries of ``cand`` that are not repeats of an earlier one; and whether the
    row found all ``n``."""
    order = np.argsort(cand, axis=1, kind="stable")
    srt = np.take_along_axis(cand, order, 1)
    first_sorted = np.concatenate([np.ones((len(cand), 1), bool), srt[:, 1:] != srt[:, :-1]], axis=1)
    first = np.empty_like(first_sorted)
    np.put_along_axis(first, order, first_sorted, 1)
    keep = valid & first
    rank = np.argsort(~keep, axis=1, kind="stable")[:, :n]  # kept entries first, in their random order
    chosen = np.take_along_axis(cand, rank, 1)
    full = np.take_along_axis(keep, rank, 1).all(1)
    return chosen, full


def phase_negatives(ds: DemoSet, positive: np.ndarray, n_neg: int, gap: float,
                    rng: np.random.Generator) -> np.ndarray:
    """(N, n_neg) phase-misaligned same-subtask negatives (module docstring, step 3); −1 = empty slot.

    Fast path: within a subtask sorted by phase the misaligned items of an anchor are a prefix (phase ≤ φ − gap)
    and a suffix (phase ≥ φ + gap), so a uniform draw from their union is two ``searchsorted`` and an offset; draws
    from the anchor's own episode, its positive or repeats are dropped. Rows short of ``n_neg`` after that (few
    misaligned items) take the exact dense path."""
    out = np.full((len(ds), n_neg), -1, np.int64)
    draws = 3 * n_neg
    for s_code in np.unique(ds.subtask):
        members = np.nonzero(ds.subtask == s_code)[0]
        mem = members[np.argsort(ds.phase[members], kind="stable")]
        ph = ds.phase[mem]
        for s in range(0, len(mem), CHUNK):
            rows = mem[s:s + CHUNK]
            lo = np.searchsorted(ph, ds.phase[rows] - gap + 1e-12, side="right")  # phase ≤ φ − gap
            hi = np.searchsorted(ph, ds.phase[rows] + gap - 1e-12, side="left")  # phase ≥ φ + gap
            n_ok = lo + (len(mem) - hi)
            u = np.floor(rng.random((len(rows), draws)) * np.maximum(n_ok, 1)[:, None]).astype(np.int64)
            pos_idx = np.where(u < lo[:, None], u, hi[:, None] + (u - lo[:, None]))
            cand = mem[np.minimum(pos_idx, len(mem) - 1)]
            valid = (n_ok[:, None] > 0) & (ds.episode[cand] != ds.episode[rows][:, None])
            valid &= cand != positive[rows][:, None]
            chosen, full = _first_valid(cand, valid, n_neg)
            out[rows[full]] = chosen[full]
            if (~full).any():
                out[rows[~full]] = _dense_negatives(ds, rows[~full], members, positive, n_neg, gap, rng)
    return out


def mine(emb: np.ndarray, ds: DemoSet, cfg: MiningConfig, rng: np.random.Generator) -> Mined:
    """One mining pass over every anchor of ``ds`` with embeddings ``emb`` (N, dim) of the current encoder."""
    t, info = {}, {}
    t0 = time.perf_counter()
    emb = np.ascontiguousarray(emb, np.float32)
    if cfg.no_semantic_filter:
        pos, cost = dtw_argmin_same_task(ds, cfg.dtw_batch)
        t["dtw_s"] = time.perf_counter() - t0
    else:
        top, _ = semantic_topk(emb, ds.episode, 1 if cfg.no_dtw else cfg.top_k)
        t["semantic_s"] = time.perf_counter() - t0
        if cfg.no_dtw:
            pos, cost = top[:, 0].copy(), np.full(len(ds), np.nan)
        else:
            t1 = time.perf_counter()
            pos, cost, costs = dtw_argmin(ds, top, batch=cfg.dtw_batch, all_costs=True)
            t["dtw_s"] = time.perf_counter() - t1
    t2 = time.perf_counter()
    neg = phase_negatives(ds, pos, cfg.n_negatives, cfg.phase_gap, rng)
    if cfg.hard_negatives:
        hard = hard_negatives(ds, top, costs, pos, cost, cfg.n_negatives, cfg.hard_cost_ratio)
        info["hard_negatives_per_anchor"] = float((hard >= 0).sum(1).mean())
        neg = merge_negatives(hard, neg)
    t["negatives_s"] = time.perf_counter() - t2
    t["mine_s"] = time.perf_counter() - t0
    return Mined(pos, cost, neg, t, info)


def fraction_changed(previous: np.ndarray, current: np.ndarray) -> float:
    """Share of anchors whose positive differs between two cycles (the ε stop rule compares it with ε)."""
    previous, current = np.asarray(previous), np.asarray(current)
    if previous.shape != current.shape:
        raise ValueError(f"positives of different sizes: {previous.shape} vs {current.shape}")
    return float(np.mean(previous != current)) if len(current) else 0.0


def should_stop(changed: float | None, cycles_done: int, cfg: MiningConfig) -> str | None:
    """Why training stops before another cycle (None: go on). ``changed``: share of positives that changed at this
    mining (None at the first mining, which has nothing to compare with)."""
    if changed is not None and changed < cfg.epsilon:
        return f"positives stable: {changed:.1%} changed < epsilon {cfg.epsilon:.0%}"
    if cycles_done >= cfg.max_cycles:
        return f"max_cycles {cfg.max_cycles} reached"
    return None


__all__ = ["Mined", "dtw_argmin", "dtw_argmin_same_task", "fraction_changed", "hard_negatives", "merge_negatives",
           "mine", "phase_negatives",
           "semantic_topk", "should_stop"]

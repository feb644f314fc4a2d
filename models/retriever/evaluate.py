"""Direct retriever evaluation (paper: Recall@K against the offline DTW-defined positive).

    bench = RecallBench.build(queries, library, q_table, lib_table)    # validation queries vs library items
    bench.relevant[q]          # the DTW-best library item of q's subtask, from q's *recorded future* (offline only)
    scores = bench.score(ranked)   # Recall@1/5/10 and the share of top-1 results with the query's subtask

Rankers (each returns (Q, K) library indices, best first):
    cosine_rank(q_emb, lib_emb, K)                 # an encoder's own ranking over the whole library
    filtered_rank(q_emb, lib_emb, q_text, lib_text, K, top=64)   # semantic hard-filter: keep the library items of
                                                   # the 64 highest instruction cosines (frozen MiniLM; ties kept),
                                                   # rank those by the encoder
    filter_keeps(q_text, lib_text, relevant)       # how often that filter keeps the relevant item at all
    text_rank(q_text, lib_text, K, rng)            # text-only baseline: instruction cosine (ties broken at random)
    l2_rank(q_feat, lib_feat, K)                   # frozen-features baseline: L2 nearest neighbour

"Same subtask" is the semantic subtask name (``open_drawer`` is the same subtask in DrawerPlace and DrawerThenSort).
The relevance target uses the query's waypoints; no ranker sees them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from models.retriever.data import DemoSet
from models.retriever.dtw import dtw_pairs
from models.retriever.features import FeatureTable

CHUNK = 1024


def relevance(queries: DemoSet, library: DemoSet) -> tuple[np.ndarray, np.ndarray]:
    """(Q,) index of each query's DTW-best library item of the same subtask (−1: none), and its cost."""
    rel = np.full(len(queries), -1, np.int64)
    cost = np.full(len(queries), np.inf)
    for s in np.unique(queries.subtask):
        qi = np.nonzero(queries.subtask == s)[0]
        li = np.nonzero(library.subtask == s)[0]
        if s < 0 or not len(li):
            continue
        ia = np.repeat(qi, len(li))
        ib = np.tile(li, len(qi))
        c = dtw_pairs(queries.waypoints, library.waypoints, ia, ib).reshape(len(qi), len(li))
        best = np.argmin(c, axis=1)
        rel[qi], cost[qi] = li[best], c[np.arange(len(qi)), best]
    return rel, cost


def _topk(scores: np.ndarray, k: int) -> np.ndarray:
    k = min(k, scores.shape[1])
    top = np.argpartition(-scores, k - 1, axis=1)[:, :k]
    order = np.argsort(-np.take_along_axis(scores, top, 1), axis=1, kind="stable")
    return np.take_along_axis(top, order, 1)


def cosine_rank(q_emb: np.ndarray, lib_emb: np.ndarray, k: int) -> np.ndarray:
    return np.concatenate([_topk(q_emb[s:s + CHUNK] @ lib_emb.T, k) for s in range(0, len(q_emb), CHUNK)])


def text_vectors(table: FeatureTable) -> np.ndarray:
    """(N, 768) concatenated (global, subtask) MiniLM vectors / √2: cosine = mean of the two instruction cosines."""
    t = table.text[table.text_index]  # (N, 2, 384)
    return (t.reshape(len(table), -1) / np.sqrt(2.0)).astype(np.float32)


def text_rank(q_text: np.ndarray, lib_text: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """Instruction cosine; identical instructions tie, and ties are broken by a seeded random jitter (1e-6)."""
    out = []
    for s in range(0, len(q_text), CHUNK):
        sc = q_text[s:s + CHUNK] @ lib_text.T
        out.append(_topk(sc + 1e-6 * rng.random(sc.shape), k))
    return np.concatenate(out)


def filtered_rank(q_emb, lib_emb, q_text, lib_text, k: int, top: int = 64) -> np.ndarray:
    """Semantic hard-filter at query time: keep the library items whose instruction cosine is at least the
    ``top``-th highest (ties kept: items with the same instructions are equally compatible, and cutting a tie at
    random would drop relevant ones), then rank those by the encoder's cosine."""
    out = []
    for s in range(0, len(q_emb), CHUNK):
        keep = _filter_mask(q_text[s:s + CHUNK] @ lib_text.T, top)
        sc = q_emb[s:s + CHUNK] @ lib_emb.T
        out.append(_topk(np.where(keep, sc, -np.inf), k))
    return np.concatenate(out)


def _filter_mask(tx: np.ndarray, top: int) -> np.ndarray:
    """(c, L) instruction cosines → (c, L) bool: the items the semantic filter keeps (cosine at least the query's
    ``top``-th highest, ties kept)."""
    t = min(top, tx.shape[1])
    thr = -np.partition(-tx, t - 1, axis=1)[:, t - 1:t]  # the top-th highest cosine of each query
    return tx >= thr - 1e-6


def filter_keeps(q_text, lib_text, relevant: np.ndarray, top: int = 64) -> dict:
    """What the query-time instruction filter of ``filtered_rank`` does to the relevance target: the share [%] of
    queries (with a relevant item) whose relevant item survives the filter, and the share whose relevant item has
    the query's own instructions (cosine 1). Below 100 % the filter removes items the motion would have matched —
    e.g. the same reach with a cube of another colour, which DTW finds and the instruction cosine ranks lower."""
    ok = np.nonzero(relevant >= 0)[0]
    kept, same = [], []
    for s in range(0, len(ok), CHUNK):
        q = ok[s:s + CHUNK]
        tx = q_text[q] @ lib_text.T
        rows = np.arange(len(q))
        kept.append(_filter_mask(tx, top)[rows, relevant[q]])
        same.append(tx[rows, relevant[q]] >= 1 - 1e-5)
    kept, same = (np.concatenate(x) if x else np.zeros(0, bool) for x in (kept, same))
    return {"relevant_kept": float(100 * kept.mean()) if len(kept) else 0.0,
            "relevant_same_instructions": float(100 * same.mean()) if len(same) else 0.0}


def l2_rank(q_feat: np.ndarray, lib_feat: np.ndarray, k: int) -> np.ndarray:
    lib_sq = (lib_feat ** 2).sum(1)
    return np.concatenate([_topk(-(lib_sq[None] - 2 * q_feat[s:s + CHUNK] @ lib_feat.T), k)
                           for s in range(0, len(q_feat), CHUNK)])


@torch.no_grad()
def frozen_features(embedder, table: FeatureTable, batch_size: int = 512) -> np.ndarray:
    """Image + proprio tower outputs of an *untrained* encoder (no text), for the frozen-features L2 baseline."""
    m = embedder.model.eval()
    out = []
    for s in range(0, len(table), batch_size):
        x = table.inputs(np.arange(s, min(s + batch_size, len(table))))
        img = torch.cat([m.cams[c](x.images[c]) for c in m.config.cameras], dim=1)
        out.append(torch.cat([m.image_proj(img), m.proprio(x.proprio)], dim=1).numpy())
    return np.concatenate(out) if out else np.zeros((0, 1), np.float32)


@dataclass
class RecallBench:
    queries: DemoSet
    library: DemoSet
    relevant: np.ndarray  # (Q,) library index, −1 = no same-subtask item
    relevant_cost: np.ndarray
    ks: tuple[int, ...] = (1, 5, 10)

    @classmethod
    def build(cls, queries: DemoSet, library: DemoSet, ks=(1, 5, 10)) -> "RecallBench":
        rel, cost = relevance(queries, library)
        return cls(queries, library, rel, cost, tuple(ks))

    @property
    def max_k(self) -> int:
        return max(self.ks)

    def score(self, ranked: np.ndarray) -> dict:
        """Recall@K [%] over queries that have a relevant item, and the share [%] of top-1 with the query's subtask."""
        ok = self.relevant >= 0
        hit = ranked[ok] == self.relevant[ok][:, None]
        out = {f"recall@{k}": float(100 * hit[:, :k].any(1).mean()) if ok.any() else 0.0 for k in self.ks}
        out["top1_same_subtask"] = float(100 * np.mean(self.library.subtask[ranked[:, 0]] == self.queries.subtask))
        out["queries"] = int(ok.sum())
        return out


__all__ = ["RecallBench", "cosine_rank", "filter_keeps", "filtered_rank", "frozen_features", "l2_rank", "relevance",
           "text_rank", "text_vectors"]

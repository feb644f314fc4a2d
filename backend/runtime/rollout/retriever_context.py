"""The RD-Encoder as a rollout's context source: the live query embedded by the retriever, the library ranked by
cosine similarity.

    source = RetrieverContext.from_checkpoint(pool, "data/retriever/full")       # embeds the pool once (or cached)
    got = source.retrieve(ContextQuery(...), n=3)       # Retrieval: demos farthest first, ids, cosine scores

Candidates are the library windows of the query's subtask, found from the instructions alone
(``InstructionIndex``, as ``PhaseNNContext`` does); the retriever's query path reads the two instructions, the
current camera frames and the proprio (``Embedder.embed_query``). The pool's vectors are an in-memory matrix,
embedded from the same ``WindowCache`` the policy reads its demos from, and optionally kept on disk under a key
of the checkpoint's weights and the pool's ids (the evaluation's worker processes then embed it once).
"""

from __future__ import annotations

import numpy as np

from backend.runtime.rollout.context import ContextQuery, ContextSource, Retrieval
from models.policy.instruction_match import InstructionIndex


SCORE_TIE = 1e-5  # cosines that round to the same multiple of this rank as equal


def rank_scores(scores: np.ndarray, n: int, tie: float = SCORE_TIE) -> np.ndarray:
    """The indices of the ``n`` best ``scores``, best first; scores that round to the same multiple of ``tie``
    in candidate order (two that straddle a rounding boundary still rank by value). At a subtask's start several windows score alike to the 6th decimal (0.9999988 three times), and the
    float noise between two processes embedding the same query (~1e-7) then decided which demo sat where in the
    prompt: rounding to ``tie`` first makes the order a property of the data, not of the process."""
    key = np.round(np.asarray(scores, np.float64) / tie)
    return np.argsort(-key, kind="stable")[:n]


class RetrieverContext(ContextSource):
    """Args:
    pool: a ``WindowCache`` of the library's micro-demos at the policy's image sizes.
    embedder: the retriever (``models.policy.retriever_contexts.load_retriever``).
    vectors: (len(pool), dim) the pool's embeddings (None: embedded here).
    name: the context's name in the rollout's records ("retriever", "retriever-no-dtw", ...).
    info: what the retriever is (checkpoint, sha256, ablation), copied into every Retrieval's info.
    rerank_top_k: K > 0: the K best by cosine are re-ranked by observation distance (small camera images +
        proprio, ``ObservationDistance``), as the policy's training contexts were when it was trained with
        ``--rerank-top-k K``; the Retrieval's scores stay the cosines, its info gains the distances.
    distance: the re-ranking's ``ObservationDistanceConfig`` (None: its defaults, as training used).
    share_subtasks: candidates with the query's exact subtask instruction from every task (``InstructionIndex``).
    """

    name = "retriever"

    def __init__(self, pool, embedder, vectors=None, name: str = "retriever", info: dict | None = None,
                 rerank_top_k: int = 0, distance=None, share_subtasks: bool = True):
        from models.policy.retriever_contexts import embed_windows, observation_distance

        self.pool, self.embedder, self.name = pool, embedder, name
        self.info = dict(info or {})
        self.rerank_top_k = int(rerank_top_k)
        self.distance = observation_distance(pool, distance) if self.rerank_top_k else None
        self.index = InstructionIndex(pool.task, pool.global_instruction, pool.subtask_instruction, share_subtasks)
        self.vectors = embed_windows(embedder, pool) if vectors is None else np.asarray(vectors, np.float32)
        if self.vectors.shape != (len(pool), embedder.dim):
            raise ValueError(f"pool vectors have shape {self.vectors.shape}, expected ({len(pool)}, {embedder.dim})")

    @classmethod
    def from_checkpoint(cls, pool, path, context: str = "retriever", cache_dir=None,
                        rerank_top_k: int = 0, distance=None, share_subtasks: bool = True) -> "RetrieverContext":
        """Load the retriever at ``path`` (a checkpoint or a run dir: its last cycle) for provider name ``context``
        and embed ``pool`` with it; ``cache_dir``: keep / reuse the pool's vectors there."""
        from models.policy.retriever_contexts import cached_embeddings, load_retriever

        emb, info = load_retriever(path, context)
        vectors = cached_embeddings(emb, info, pool, cache_dir) if cache_dir is not None else None
        return cls(pool, emb, vectors, name=context, info=info, rerank_top_k=rerank_top_k, distance=distance,
                   share_subtasks=share_subtasks)

    def retrieve(self, query: ContextQuery, n: int) -> Retrieval:
        if n == 0:
            return Retrieval([], [], [])
        c = self.index.candidates(query.instruction, query.subtask_instruction)
        q = self.embedder.embed_query(query.instruction, query.subtask_instruction, query.images, query.proprio)
        s = self.vectors[c] @ q
        info = {"retriever": self.info.get("checkpoint"), "candidates": int(len(c))}
        if self.distance is None:
            order = rank_scores(s, n)
        else:  # the K best by cosine, nearest observation first (ties: in cosine order)
            top = rank_scores(s, self.rerank_top_k)
            d = self.distance(query.images, query.proprio, c[top])
            near = np.argsort(d, kind="stable")[:n]
            order, info["distances"] = top[near], d[near]
        while len(order) < n:  # fewer windows than asked: repeat the best ones
            order = np.concatenate([order, order[: n - len(order)]])
        order = order[::-1]  # farthest first: the best sits right before the query
        if "distances" in info:
            info["distances"] = [float(x) for x in np.resize(info["distances"], n)[::-1]]
        idx = c[order]
        return Retrieval([self.pool.window(int(i)) for i in idx], [self.pool.demo_id[int(i)] for i in idx],
                         s[order].astype(float).tolist(), info)


__all__ = ["RetrieverContext", "SCORE_TIE", "rank_scores"]

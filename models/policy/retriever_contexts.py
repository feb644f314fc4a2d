"""RD-Encoder contexts for training: the retriever's embeddings rank the pool for each query window.

    info = register_retriever("retriever", "data/retriever/full")      # a run dir (latest cycle) or a cycle dir
    provider = make_provider("retriever", pool, queries)               # embeds pool and queries once
    idx = provider(qi, n=3, rng=rng)                                   # pool indices, farthest first

The three provider names and the retriever each needs (``MiningConfig.variant`` in its provenance):

    retriever              the full RD-Encoder (DTW positives within the semantic top-K)     → mining "full"
    retriever-no-dtw       trained with ``no_dtw`` (positive = semantic nearest neighbour)   → "no_dtw"
    retriever-no-semantic  trained with ``no_semantic_filter`` (DTW over the whole task)    → "no_semantic_filter"

Pool and query windows are embedded with the retriever's *query path* from what a robot observes — the two
instructions, the camera images and the proprio of the window start (``embed_windows``); the windows' actions are
never read. Candidates are the pool windows of the query's task and subtask from other episodes (what
``Retriever.retrieve(task=, subtask=, exclude_episode=)`` filters by), ranked by cosine similarity.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import numpy as np

from models.policy.contexts import _Grouped, register_provider
from models.policy.data import WindowCache

EXPECTED_MINING = {"retriever": "full", "retriever-no-dtw": "no_dtw", "retriever-no-semantic": "no_semantic_filter"}
EMBED_BATCH = 256
STATE = "state.json"  # models.retriever.train.STATE (not imported: that module pulls in numba)


def resolve_checkpoint(path) -> Path:
    """A retriever checkpoint dir: ``path`` itself, or the last completed cycle of the run dir ``path``."""
    from models.retriever.checkpoint import CONFIG
    from models.retriever.errors import CheckpointError

    path = Path(path)
    if (path / CONFIG).is_file():
        return path
    if (path / STATE).is_file():
        try:
            done = int(json.loads((path / STATE).read_text())["completed"])
        except (OSError, ValueError, KeyError, TypeError) as e:
            raise CheckpointError(f"{path / STATE}: unreadable retriever run state ({e})") from e
        return path / f"cycle_{done}"
    raise CheckpointError(f"{path} is neither a retriever checkpoint (no {CONFIG}) nor a run dir (no {STATE}): "
                          "train one with `icivla retriever train`")


def mining_variant(checkpoint: Path) -> str | None:
    """The ablation a checkpoint was trained with ("full", "no_dtw", "no_semantic_filter"), or None if unrecorded."""
    from models.retriever.checkpoint import read_provenance
    from models.retriever.configuration_retriever import MiningConfig

    m = read_provenance(checkpoint).get("mining")
    return MiningConfig.from_dict(m).variant if isinstance(m, dict) else None


def load_retriever(path, context: str = "retriever", minilm=None):
    """(Embedder, info) for the provider name ``context``; a checkpoint trained with another ablation is refused."""
    from models.retriever.checkpoint import CONFIG, load_checkpoint

    if context not in EXPECTED_MINING:
        raise ValueError(f"unknown retriever context {context!r}; known: {sorted(EXPECTED_MINING)}")
    ck = resolve_checkpoint(path)
    emb = load_checkpoint(ck, minilm=minilm)
    got, want = mining_variant(ck), EXPECTED_MINING[context]
    if got is not None and got != want:
        flag = {"full": "", "no_dtw": " --no-dtw", "no_semantic_filter": " --no-semantic-filter"}[want]
        raise ValueError(f"context {context!r} needs a retriever trained with mining variant {want!r} "
                         f"(`icivla retriever train{flag}`); {ck} was trained as {got!r}")
    sha = json.loads((ck / CONFIG).read_text()).get("sha256")
    return emb, {"context": context, "checkpoint": str(ck), "sha256": sha, "mining_variant": got, "dim": emb.dim}


def embed_windows(embedder, cache: WindowCache, batch_size: int = EMBED_BATCH, progress=None) -> np.ndarray:
    """(N, dim) unit vectors of every window from its instructions, images and proprio (never its actions)."""
    from models.retriever.features import FeatureTable

    missing = [c for c in embedder.config.cameras if c not in cache.images]
    if missing:
        raise ValueError(f"the windows have no {missing} images, which the retriever reads (has {sorted(cache.images)})")
    cams = embedder.config.cameras
    out = np.zeros((len(cache), embedder.dim), np.float32)
    for s in range(0, len(cache), batch_size):
        idx = range(s, min(s + batch_size, len(cache)))
        table = FeatureTable.build(
            [(cache.global_instruction[i], cache.subtask_instruction[i]) for i in idx],
            [{c: np.asarray(cache.images[c][i]) for c in cams} for i in idx],
            np.asarray(cache.proprio[s: idx.stop], np.float32), embedder.config, embedder.text)
        out[s: idx.stop] = embedder.embed_table(table, batch_size)
        if progress:
            progress(len(idx))
    return out


def vectors_key(cache: WindowCache, info: dict) -> str:
    """What a cached embedding of ``cache`` depends on: the retriever's weights, the image sizes and the windows."""
    h = hashlib.sha1()
    h.update(str(info.get("sha256")).encode())
    h.update(repr(sorted((cache.meta.get("image_sizes") or {}).items())).encode())
    h.update("\n".join(cache.demo_id).encode())
    return h.hexdigest()[:16]


def cached_embeddings(embedder, info: dict, cache: WindowCache, cache_dir=None) -> np.ndarray:
    """``embed_windows`` once per retriever and window set: with ``cache_dir``, the vectors are kept there as
    ``retriever-vectors-<vectors_key>.npy`` (written beside and renamed) and read back by the next run or rollout."""
    if cache_dir is None:
        return embed_windows(embedder, cache)
    f = Path(cache_dir) / f"retriever-vectors-{vectors_key(cache, info)}.npy"
    if f.is_file():
        vectors = np.load(f)
        if vectors.shape == (len(cache), embedder.dim):
            return vectors
    vectors = embed_windows(embedder, cache)
    f.parent.mkdir(parents=True, exist_ok=True)
    tmp = f.with_name(f".{f.stem}.{os.getpid()}.npy")
    np.save(tmp, vectors)
    tmp.replace(f)
    return vectors


class RetrieverNeighbours(_Grouped):
    """Same task + subtask, other episodes, highest RD-Encoder cosine; with ``rerank_top_k`` K > 0, the K best by
    cosine re-ranked by ``ObservationDistance`` (the closed loop's ``RetrieverContext`` does the same). With
    ``rng``, n are drawn from the best ``draw`` × n (2, as ``PhaseNeighbours`` does, so training sees some variety
    of contexts).

    Args:
        pool / queries: the context windows and the query windows.
        embedder: the retriever (``load_retriever``).
        pool_vectors / query_vectors: precomputed embeddings (else computed here, once).
        rerank_top_k: K (0: rank by cosine alone).
        draw: with ``rng``, the n demos are drawn from the best ``draw`` × n (1: always the best n).
        episode_share: with ``rng`` and a value below 1, each query's candidates come from a random share of the
            pool's episodes, drawn log-uniformly in [episode_share, 1] per query: a 2,400-episode training pool
            then also shows the neighbours a 60- or 600-episode library would give (farther ones), which a policy
            that corrects its nearest demo (``action_reference="demo"``) must learn to correct.
    """

    name = "retriever"

    def __init__(self, pool: WindowCache, queries: WindowCache, embedder, pool_vectors=None, query_vectors=None,
                 rerank_top_k: int = 0, draw: int = 2, episode_share: float = 1.0):
        super().__init__(pool, queries)
        self.embedder = embedder
        self.rerank_top_k, self.draw, self.episode_share = int(rerank_top_k), int(draw), float(episode_share)
        if self.draw < 1:
            raise ValueError(f"draw must be >= 1, got {draw}")
        if not 0.0 < self.episode_share <= 1.0:
            raise ValueError(f"episode_share must be in (0, 1], got {episode_share}")
        _, self.episode_code = np.unique(self.pool_episode, return_inverse=True)
        self.n_episodes = int(self.episode_code.max()) + 1 if len(self.episode_code) else 0
        self.distance = observation_distance(pool) if self.rerank_top_k else None
        self.pool_vectors = embed_windows(embedder, pool) if pool_vectors is None else np.asarray(pool_vectors)
        if query_vectors is not None:
            self.query_vectors = np.asarray(query_vectors)
        elif queries is pool:
            self.query_vectors = self.pool_vectors
        else:
            self.query_vectors = embed_windows(embedder, queries)
        if self.pool_vectors.shape != (len(pool), embedder.dim) or len(self.query_vectors) != len(queries):
            raise ValueError("precomputed vectors do not match the pool / queries")

    def scores(self, qi: int, candidates: np.ndarray) -> np.ndarray:
        return self.pool_vectors[candidates] @ self.query_vectors[qi]

    def __call__(self, qi: int, n: int, rng: np.random.Generator | None = None) -> list[int]:
        if n == 0:
            return []
        c = self.candidates(qi)
        if rng is not None and self.episode_share < 1.0 and len(c):
            c = self.episode_subset(c, rng)
        chosen: list[int] = []
        if len(c):
            order = c[np.argsort(-self.scores(qi, c), kind="stable")]
            if self.distance is not None:
                order = order[: self.rerank_top_k]
                order = order[np.argsort(self.distance.between(self.queries, qi, order), kind="stable")]
            if rng is not None and self.draw > 1 and len(order) > n:
                top = order[: self.draw * n]
                order = top[np.sort(rng.choice(len(top), size=n, replace=False))]
            chosen = order[:n][::-1].tolist()  # farthest first: the best sits right before the query
        return self.fill(chosen, n, self.by_task.get(self.queries.task[qi], np.zeros(0, np.int64)), rng)

    def episode_subset(self, candidates: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """The candidates of a random share of the pool's episodes (``episode_share``); all of them if that share
        holds none."""
        share = float(np.exp(rng.uniform(np.log(self.episode_share), 0.0)))
        keep = rng.random(self.n_episodes) < share
        sub = candidates[keep[self.episode_code[candidates]]]
        return sub if len(sub) else candidates


def observation_distance(pool: WindowCache, cfg=None):
    """The ``ObservationDistance`` that re-ranks ``pool``'s windows, proprio normalised with its statistics
    (``cfg``: an ``ObservationDistanceConfig``, None: its defaults)."""
    from models.normalization import NormStats
    from models.policy.observation_distance import ObservationDistance

    stats = pool.meta.get("norm_stats")
    if stats is None:
        raise ValueError("the pool carries no norm_stats in its meta: re-ranking normalises proprio with them")
    return ObservationDistance(pool, NormStats.from_json(stats).proprio, cfg)


def register_retriever(context: str, path, minilm=None, rerank_top_k: int = 0, draw: int = 2,
                       cache_dir=None, episode_share: float = 1.0) -> dict:
    """Load the retriever at ``path`` once and register provider ``context`` to rank with it (its best
    ``rerank_top_k`` re-ranked by observation distance, when > 0; training draws from the best ``draw`` × n, among
    the episodes of a random share of at least ``episode_share`` of the pool).
    ``cache_dir``: keep / reuse the windows' embeddings there (``cached_embeddings``). Returns its info."""
    emb, info = load_retriever(path, context, minilm=minilm)

    def provider(pool, queries):
        pool_v = cached_embeddings(emb, info, pool, cache_dir)
        query_v = pool_v if queries is pool else cached_embeddings(emb, info, queries, cache_dir)
        return RetrieverNeighbours(pool, queries, emb, pool_v, query_v, rerank_top_k=rerank_top_k, draw=draw,
                                   episode_share=episode_share)

    register_provider(context, provider)
    return info | ({"rerank_top_k": int(rerank_top_k)} if rerank_top_k else {}) | (
        {"draw": int(draw)} if draw != 2 else {}) | ({"episode_share": episode_share} if episode_share < 1 else {})


__all__ = ["EXPECTED_MINING", "RetrieverNeighbours", "cached_embeddings", "embed_windows", "load_retriever",
           "mining_variant", "observation_distance", "register_retriever", "resolve_checkpoint", "vectors_key"]

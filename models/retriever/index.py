"""The live index: retriever embeddings in the library's vector column, and top-K retrieval for the runtime.

    index_library(library, embedder)                      # embed every library item (or only those without a vector)
    embed_episode(library, embedder, "ep-7")              # after an insert: that episode's items, searchable at once
    r = Retriever(library, embedder)
    r.retrieve(Query(...), k=3, task=None, subtask=None, exclude_episode=None)   # [(demo_id, cosine score), ...]

Vectors are unit length, and ``Library.search`` ranks by squared L2 distance d² = 2 − 2 cos, so its order is the
cosine order and the score returned is cos = 1 − d²/2. ``Library.search`` is exact: an in-memory index partitioned
by (task, subtask) and searched by branch and bound over small cells (``backend/library/vector_index.py``; speed
against faiss in bench/retrieval_bench.py). Nothing is rebuilt when an item is added: the index follows the
library's commit log (``backend/library/live_index.py``), so an item is searchable the moment its add commits, and
deleting an episode (``Library.delete_episode``) removes its rows, vectors included, from the next search.

Embed on insert: ``library.set_embedder(embedder.embed_demos)`` (the workbench's ``RetrievalService`` does it when
a checkpoint is loaded) makes every later ``add_episode`` write the vectors in the add's own commit; without it a
caller embeds after the add with ``embed_episode`` (or ``insert_hook(embedder)`` where a hook is taken).
"""

from __future__ import annotations

import numpy as np

from models.retriever.embedder import Embedder, Query
from models.retriever.errors import CheckpointError

SET_BATCH = 4096  # vectors per set_vectors commit


def _check_dim(library, embedder: Embedder) -> None:
    want = library.config.vector_dim
    if embedder.dim != want:
        raise CheckpointError(f"the encoder makes {embedder.dim}-d vectors; the library's vector column is {want}-d")


def index_library(library, embedder: Embedder, only_missing: bool = False, batch_size: int = 512,
                  progress=None, note: str = "retriever index") -> dict:
    """Embed every micro-demo of ``library`` (``only_missing``: those with no vector yet) into its vector column."""
    _check_dim(library, embedder)
    todo = None
    if only_missing:
        todo = {d for d, v in library.vectors().items() if v is None}
    demos = [d for d in library.demos() if todo is None or d.demo_id in todo]
    n = 0
    for s in range(0, len(demos), SET_BATCH):
        chunk = demos[s:s + SET_BATCH]
        vecs = embedder.embed_table(embedder.table(chunk), batch_size)
        n += library.set_vectors([d.demo_id for d in chunk], vecs, note=note)
        if progress:
            progress(len(chunk), len(demos))
    return {"embedded": n, "total_demos": library.counts()[0]}


def embed_episode(library, embedder: Embedder, episode_id: str) -> int:
    """Embed and store the vectors of one episode's micro-demos (call after ``Library.add_episode``)."""
    _check_dim(library, embedder)
    demos = library.demos(episode_id=episode_id)
    if not demos:
        return 0
    return library.set_vectors([d.demo_id for d in demos], embedder.embed_demos(demos),
                               note=f"retriever embed-on-insert {episode_id}")


def insert_hook(embedder: Embedder):
    """A callable ``(library, add_result) -> int`` that embeds the episode just added."""
    return lambda library, res: embed_episode(library, embedder, res.episode_id)


class Retriever:
    """Top-K micro-demos for a live query, from the library's vector column."""

    def __init__(self, library, embedder: Embedder):
        _check_dim(library, embedder)
        self.library = library
        self.embedder = embedder

    def retrieve(self, query: Query | np.ndarray, k: int = 3, task: str | None = None, subtask: str | None = None,
                 exclude_episode: str | None = None) -> list[tuple[str, float]]:
        """[(demo_id, cosine score)] best first. ``query``: a ``Query`` or an already computed vector (dim,)."""
        if not isinstance(k, int) or k < 1:
            raise ValueError(f"k must be a positive integer, got {k!r}")
        vec = self.embedder.embed(query) if isinstance(query, Query) else np.asarray(query, np.float32)
        if vec.shape != (self.embedder.dim,):
            raise ValueError(f"query vector must have shape ({self.embedder.dim},), got {vec.shape}")
        rows = self.library.search(vec, k, task=task, subtask=subtask, exclude_episode=exclude_episode)
        return [(r["demo_id"], float(1.0 - r["_distance"] / 2.0)) for r in rows]


__all__ = ["Retriever", "embed_episode", "index_library", "insert_hook"]

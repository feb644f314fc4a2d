"""The library's search index kept in step with its commit log: ``Library.search`` reads a ``VectorIndex`` of the
committed vectors, and each later commit is applied to it, not rebuilt.

    live = LiveIndex(dim=256)
    with live.at(library) as index:         # the index at the library's latest committed version
        index.search(q, 3, task=..., subtask=..., exclude_episode=...)

How it follows the log: the index remembers the history ``seq`` it reflects. On the next read it applies the
entries since: ``add`` / ``delete`` / ``relabel`` of an episode drop that episode's rows and re-read its committed
rows (an added item is searchable at once, a deleted one gone, a relabelled one under its new subtask); a
``set_vectors`` made through this ``Library`` object (it tells us the ids: ``note_vectors``) re-reads the episodes
of those ids; ``compact`` changes no data. What it cannot follow row by row — a ``set_vectors`` by another process
(its ids are not in the log) or a ``recover`` — reloads the whole vector column (the one full read; there is no
index to train either way).
"""

from __future__ import annotations

import contextlib
import threading
from typing import Iterator

import numpy as np

from backend.library.query import select
from backend.library.table_schema import SUMMARY_COLUMNS, sql_str
from backend.library.vector_index import VectorIndex, VectorIndexConfig

NO_DATA_OPS = {"compact", "create"}
EPISODE_OPS = {"add", "delete", "relabel"}
IN_BATCH = 500  # ids per SQL IN (...) list


class LiveIndex:
    """Args:
    dim: the library's vector width.
    config: the index's cells (``VectorIndexConfig``).
    """

    def __init__(self, dim: int, config: VectorIndexConfig | None = None):
        self.dim, self.config = dim, config
        self.index: VectorIndex | None = None
        self.seq: int | None = None
        self.full_loads = 0  # how often the whole column was read (tests and the bench check it stays rare)
        self._lock = threading.RLock()
        self._local: dict[int, list[str]] = {}  # set_vectors seq -> its demo ids (made by this process)

    def note_vectors(self, seq: int, demo_ids: list[str]) -> None:
        """``Library.set_vectors`` committed entry ``seq`` for ``demo_ids`` (so the update need not reload all)."""
        with self._lock:
            self._local[seq] = list(demo_ids)

    @contextlib.contextmanager
    def at(self, library) -> Iterator[VectorIndex]:
        """The index at ``library``'s latest committed version, held (locked) for the duration of the block."""
        snap = library.snapshot()
        with self._lock:
            if self.index is None or self.seq is None or snap.seq < self.seq:
                self._load(snap)
            elif snap.seq > self.seq:
                self._follow(library, snap)
            yield self.index

    # ------------------------------------------------------------------ internals

    def _rows(self, snap, where: str | None):
        cond = "vector IS NOT NULL" + (f" AND ({where})" if where else "")
        t = select(snap.demos, SUMMARY_COLUMNS + ["vector"], cond)
        if not t.num_rows:
            return
        vecs = t["vector"].combine_chunks().flatten().to_numpy(zero_copy_only=False).reshape(t.num_rows, self.dim)
        rows = t.drop_columns(["vector"]).to_pylist()
        self.index.add(np.asarray(vecs, np.float32), [(r["task"], r["subtask_name"]) for r in rows],
                       [r["episode_id"] for r in rows], [r["partition"] for r in rows], [r["source"] for r in rows],
                       rows)

    def _load(self, snap) -> None:
        self.index = VectorIndex(self.dim, self.config)
        self._rows(snap, None)
        self.seq = snap.seq
        self.full_loads += 1
        self._local = {s: ids for s, ids in self._local.items() if s > snap.seq}

    def _episodes_of(self, snap, demo_ids: list[str]) -> set[str]:
        out = set()
        for s in range(0, len(demo_ids), IN_BATCH):
            ids = ", ".join(sql_str(d) for d in demo_ids[s:s + IN_BATCH])
            out |= set(select(snap.demos, ["episode_id"], f"demo_id IN ({ids})")["episode_id"].to_pylist())
        return out

    def _follow(self, library, snap) -> None:
        entries = library.history_between(self.seq, snap.seq)
        episodes: set[str] = set()
        for h in entries:
            op = h["op"]
            if op in EPISODE_OPS and h["episode_id"]:
                episodes.add(h["episode_id"])
            elif op == "set_vectors" and h["seq"] in self._local:
                episodes |= self._episodes_of(snap, self._local.pop(h["seq"]))
            elif op not in NO_DATA_OPS:
                return self._load(snap)  # a change we cannot follow row by row
        if len(entries) != snap.seq - self.seq:
            return self._load(snap)  # a gap in the log (should not happen): be safe
        for e in episodes:
            self.index.remove_episode(e)
        eps = sorted(episodes)
        for s in range(0, len(eps), IN_BATCH):
            self._rows(snap, "episode_id IN (" + ", ".join(sql_str(e) for e in eps[s:s + IN_BATCH]) + ")")
        self.seq = snap.seq


__all__ = ["LiveIndex"]

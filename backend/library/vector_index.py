"""An exact in-memory nearest-neighbour index over the library's vectors: partitioned by (task, subtask), each
partition split into small cells, searched by branch and bound with certified bounds.

    index = VectorIndex(dim=256)
    index.add(vectors, keys=[(task, subtask), ...], episodes=[...], partitions=[...], sources=[...], payload=[...])
    index.search(q, k=3, task="DualArmLift", subtask="lift", partition="library", exclude_episode="ep-7")
    # -> [(payload, squared L2 distance), ...] nearest first, exactly what a full scan returns
    index.remove_episode("ep-7")                     # its rows are gone from every later search

Why it is exact. The ranking is squared L2, ``|q - v|² = |q|² - 2 s(v)`` with ``s(v) = q·v - |v|²/2``. A cell
keeps a fixed centre ``c``, a radius ``r ≥ |v - c|`` and ``m ≤ |v|²`` over its members, so every member has
``s(v) ≤ q·c + |q| r - m/2`` (Cauchy-Schwarz). Cells are scanned in the order of that upper bound, each scan an
exact float32 product over the cell's vectors; the search stops when the next cell's bound is below the k-th best
score found (plus a margin for float rounding). No cell that could hold a better item is skipped, so the result
equals a full scan's (ties aside). The bound only decides how much is read: where vectors cluster (retriever
embeddings do, by subtask and phase) a query reads a few cells; on structureless data it reads everything, a full
scan with a little overhead.

Nothing is rebuilt on insert or delete. An added row joins the nearest cell of its (task, subtask) partition (a new
partition starts a cell at it) and that cell's radius and ``m`` grow to cover it, so the bound stays valid; a cell
grown past ``max_cell`` is split in two (a local 2-means, that cell only). A removed row is masked at once and
dropped from its cell's arrays when half of the cell is dead. Cells are made by a recursive k-means only when the
index is built from many rows at once (``add`` of a batch: the library's load).

Filters: ``task`` / ``subtask`` pick partitions (no cell of another partition is read — what the runtime asks:
the query's subtask); ``partition`` / ``source`` / ``exclude_episode`` mask rows inside the cells read.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

BOUND_MARGIN = 1e-4  # float32 rounding of the scores and bounds (|s| ≲ |q||v|, relative error ~1e-6 per product)


@dataclass
class VectorIndexConfig:
    """Args:
    cell_size: target rows per cell when a batch is clustered. Smaller cells prune tighter but cost a Python step
        each; 64-256 keeps a cell's product at a few microseconds.
    max_cell: a cell that grows past this by inserts is split in two (so inserts cannot make one huge cell).
    kmeans_iters: Lloyd iterations per level of the recursive clustering.
    branch: clusters per level of the recursive clustering.
    min_batch_cluster: a batch smaller than this joins existing cells row by row instead of being clustered.
    seed: the clustering's random initialisation (the result of a search never depends on it).
    """

    cell_size: int = 128
    max_cell: int = 1024
    kmeans_iters: int = 6
    branch: int = 8
    min_batch_cluster: int = 256
    seed: int = 0

    def __post_init__(self):
        if self.cell_size < 1 or self.max_cell < 2 * self.cell_size:
            raise ValueError(f"need cell_size >= 1 and max_cell >= 2 * cell_size, got {self.cell_size}, "
                             f"{self.max_cell}")
        if self.kmeans_iters < 1 or self.branch < 2:
            raise ValueError("kmeans_iters must be >= 1 and branch >= 2")


def _kmeans(x: np.ndarray, k: int, iters: int, rng: np.random.Generator) -> np.ndarray:
    """Lloyd's k-means labels (n,) of rows ``x`` (n, d) into ``k`` clusters (empty clusters are re-seeded)."""
    n = len(x)
    cent = x[rng.choice(n, k, replace=False)].copy()
    x2 = np.einsum("ij,ij->i", x, x)
    lab = np.zeros(n, np.int64)
    for _ in range(iters):
        d = x2[:, None] - 2.0 * (x @ cent.T) + np.einsum("ij,ij->i", cent, cent)[None]
        lab = np.argmin(d, 1)
        for j in range(k):
            m = lab == j
            cent[j] = x[m].mean(0) if m.any() else x[rng.integers(n)]
    return lab


def _grow(arr: np.ndarray, need: int) -> np.ndarray:
    """``arr`` with room for at least ``need`` rows (capacity doubles, so n appends cost O(n))."""
    if need <= len(arr):
        return arr
    new = np.empty((max(need, 2 * len(arr), 16),) + arr.shape[1:], arr.dtype)
    new[:len(arr)] = arr
    return new


class _Cell:
    __slots__ = ("key", "centre", "radius", "min_norm2", "vecs", "half", "rows", "n", "dead")

    def __init__(self, key, centre: np.ndarray, dim: int, cap: int = 16):
        self.key, self.centre = key, centre.astype(np.float32)
        self.radius, self.min_norm2 = 0.0, math.inf
        self.vecs = np.empty((cap, dim), np.float32)
        self.half = np.empty(cap, np.float32)  # |v|² / 2
        self.rows = np.empty(cap, np.int64)
        self.n, self.dead = 0, 0

    def append(self, vecs: np.ndarray, rows: np.ndarray) -> None:
        m = len(rows)
        if self.n + m > len(self.rows):
            cap = max(2 * len(self.rows), self.n + m)
            for name in ("vecs", "half", "rows"):
                old = getattr(self, name)
                new = np.empty((cap,) + old.shape[1:], old.dtype)
                new[:self.n] = old[:self.n]
                setattr(self, name, new)
        norm2 = np.einsum("ij,ij->i", vecs, vecs)
        self.vecs[self.n:self.n + m] = vecs
        self.half[self.n:self.n + m] = 0.5 * norm2
        self.rows[self.n:self.n + m] = rows
        self.n += m
        self.radius = max(self.radius, float(np.sqrt(((vecs - self.centre) ** 2).sum(1)).max()))
        self.min_norm2 = min(self.min_norm2, float(norm2.min()))

    def keep(self, alive: np.ndarray) -> None:
        """Drop the rows whose ``alive`` flag is off (the bound's radius and m stay valid: they only cover less)."""
        m = alive[self.rows[:self.n]]
        k = int(m.sum())
        self.vecs[:k], self.half[:k], self.rows[:k] = self.vecs[:self.n][m], self.half[:self.n][m], \
            self.rows[:self.n][m]
        self.n, self.dead = k, 0


class VectorIndex:
    """Args:
    dim: the vectors' width.
    config: cell sizes and clustering (``VectorIndexConfig``).
    """

    def __init__(self, dim: int, config: VectorIndexConfig | None = None):
        self.dim, self.config = int(dim), config or VectorIndexConfig()
        self._rng = np.random.default_rng(self.config.seed)
        self.cells: list[_Cell] = []
        self.by_key: dict[tuple, list[int]] = {}  # (task, subtask) -> cell ids
        self._centres = np.empty((0, self.dim), np.float32)  # a cell's centre, row = cell id
        self._radius = np.empty(0, np.float32)
        self._min_half = np.empty(0, np.float32)
        self._codes: dict[str, dict] = {"episode": {}, "partition": {}, "source": {}}
        self._row_cell = np.empty(0, np.int64)
        self._meta = np.empty((0, 3), np.int64)  # episode, partition, source codes
        self._alive = np.empty(0, bool)
        self.payload: list = []
        self._episode_rows: dict[int, list[int]] = {}
        self.n_alive = 0
        self.last_cells_read = 0  # cells the last search read (how well the bound pruned)

    def __len__(self) -> int:
        return self.n_alive

    # ------------------------------------------------------------------ writes

    def _code(self, kind: str, value) -> int:
        codes = self._codes[kind]
        if value not in codes:
            codes[value] = len(codes)
        return codes[value]

    def _new_cell(self, key, centre: np.ndarray) -> int:
        cid = len(self.cells)
        self.cells.append(_Cell(key, centre, self.dim))
        self.by_key.setdefault(key, []).append(cid)
        self._centres = _grow(self._centres, cid + 1)
        self._radius, self._min_half = _grow(self._radius, cid + 1), _grow(self._min_half, cid + 1)
        self._centres[cid], self._radius[cid], self._min_half[cid] = centre, 0.0, np.inf
        return cid

    def _fill(self, cid: int, vecs: np.ndarray, rows: np.ndarray) -> None:
        c = self.cells[cid]
        c.append(vecs, rows)
        self._radius[cid], self._min_half[cid] = c.radius, 0.5 * c.min_norm2
        self._row_cell[rows] = cid

    def _cluster(self, key, vecs: np.ndarray, rows: np.ndarray) -> None:
        """New cells for a batch of one partition: recursive k-means down to ``cell_size`` rows a cell."""
        cfg = self.config
        stack = [np.arange(len(rows))]
        while stack:
            idx = stack.pop()
            if len(idx) <= cfg.cell_size:
                if len(idx):
                    x = vecs[idx]
                    self._fill(self._new_cell(key, x.mean(0)), x, rows[idx])
                continue
            k = min(cfg.branch, math.ceil(len(idx) / cfg.cell_size))
            lab = _kmeans(vecs[idx], k, cfg.kmeans_iters, self._rng)
            parts = [idx[lab == j] for j in range(k)]
            if max(len(p) for p in parts) == len(idx):  # identical rows: cannot split, cut in halves instead
                parts = [idx[: len(idx) // 2], idx[len(idx) // 2:]]
            stack += parts

    def _split(self, cid: int) -> None:
        """Split a cell grown past ``max_cell`` in two (that cell only); its id keeps one half."""
        c = self.cells[cid]
        c.keep(self._alive)
        vecs, rows = c.vecs[:c.n].copy(), c.rows[:c.n].copy()
        lab = _kmeans(vecs, 2, self.config.kmeans_iters, self._rng)
        if lab.all() or not lab.any():
            lab = np.arange(len(rows)) >= len(rows) // 2
        a, b = ~lab.astype(bool), lab.astype(bool)
        fresh = _Cell(c.key, vecs[a].mean(0), self.dim)
        self.cells[cid] = fresh
        self._centres[cid] = fresh.centre
        self._radius[cid], self._min_half[cid] = 0.0, np.inf
        self._fill(cid, vecs[a], rows[a])
        self._fill(self._new_cell(c.key, vecs[b].mean(0)), vecs[b], rows[b])

    def add(self, vectors: np.ndarray, keys: list[tuple], episodes: list, partitions: list, sources: list,
            payload: list) -> None:
        """Add rows: ``vectors`` (n, dim), each row's (task, subtask) key, episode, partition, source and payload
        (what ``search`` returns for it)."""
        v = np.ascontiguousarray(vectors, np.float32)
        n = len(v)
        if v.ndim != 2 or v.shape[1] != self.dim:
            raise ValueError(f"vectors must have shape (n, {self.dim}), got {v.shape}")
        if not all(len(x) == n for x in (keys, episodes, partitions, sources, payload)):
            raise ValueError("vectors, keys, episodes, partitions, sources and payload must have the same length")
        if not np.isfinite(v).all():
            raise ValueError("vectors: non-finite values")
        if n == 0:
            return
        start = len(self.payload)
        rows = np.arange(start, start + n)
        meta = np.array([[self._code("episode", e), self._code("partition", p), self._code("source", s)]
                         for e, p, s in zip(episodes, partitions, sources)], np.int64)
        self._meta, self._alive = _grow(self._meta, start + n), _grow(self._alive, start + n)
        self._row_cell = _grow(self._row_cell, start + n)
        self._meta[rows], self._alive[rows], self._row_cell[rows] = meta, True, -1
        self.payload.extend(payload)
        for r, e in zip(rows, meta[:, 0]):
            self._episode_rows.setdefault(int(e), []).append(int(r))
        self.n_alive += n
        groups: dict[tuple, list[int]] = {}
        for i, key in enumerate(keys):
            groups.setdefault(tuple(key), []).append(i)
        for key, idx in groups.items():
            idx = np.asarray(idx)
            cids = self.by_key.get(key, [])
            if len(idx) >= self.config.min_batch_cluster or not cids:
                if not cids and len(idx) < self.config.min_batch_cluster:
                    self._fill(self._new_cell(key, v[idx].mean(0)), v[idx], rows[idx])
                else:
                    self._cluster(key, v[idx], rows[idx])
                continue
            cent = self._centres[cids]
            near = np.argmin(np.einsum("ij,ij->i", cent, cent)[None] - 2.0 * (v[idx] @ cent.T), 1)
            for j in np.unique(near):
                cid = cids[j]
                sel = idx[near == j]
                self._fill(cid, v[sel], rows[sel])
                if self.cells[cid].n - self.cells[cid].dead > self.config.max_cell:
                    self._split(cid)

    def remove_episode(self, episode) -> int:
        """Remove every row of ``episode``; returns how many were alive."""
        code = self._codes["episode"].get(episode)
        if code is None:
            return 0
        rows = [r for r in self._episode_rows.pop(code, []) if self._alive[r]]
        if not rows:
            return 0
        self._alive[rows] = False
        self.n_alive -= len(rows)
        for cid in set(self._row_cell[rows].tolist()):
            c = self.cells[cid]
            c.dead += int((self._row_cell[rows] == cid).sum())
            if 2 * c.dead >= c.n:
                c.keep(self._alive)
        return len(rows)

    # ------------------------------------------------------------------ reads

    def _cells_for(self, task, subtask) -> list[int]:
        if task is None and subtask is None:
            return list(range(len(self.cells)))
        return [cid for key, cids in self.by_key.items()
                if (task is None or key[0] == task) and (subtask is None or key[1] == subtask) for cid in cids]

    def search(self, query: np.ndarray, k: int = 3, *, task=None, subtask=None, partition=None, source=None,
               exclude_episode=None) -> list[tuple]:
        """The ``k`` rows nearest to ``query`` (squared L2) among those matching the filters, as
        [(payload, squared distance)] nearest first. Exact (see the module docstring)."""
        q = np.ascontiguousarray(query, np.float32).reshape(-1)
        if q.shape != (self.dim,) or not np.isfinite(q).all():
            raise ValueError(f"query must be {self.dim} finite numbers, got shape {np.shape(query)}")
        if not isinstance(k, (int, np.integer)) or k < 1:
            raise ValueError(f"k must be a positive integer, got {k!r}")
        every = task is None and subtask is None
        nc = len(self.cells)
        cids = np.arange(nc) if every else np.asarray(self._cells_for(task, subtask), np.int64)
        self.last_cells_read = 0
        if not len(cids) or not self.n_alive:
            return []
        want = []  # (column, code) masks on the rows of a cell
        for col, kind, value in ((1, "partition", partition), (2, "source", source)):
            if value is not None:
                code = self._codes[kind].get(value)
                if code is None:
                    return []
                want.append((col, code, True))
        if exclude_episode is not None and exclude_episode in self._codes["episode"]:
            want.append((0, self._codes["episode"][exclude_episode], False))
        qn = float(np.sqrt(q @ q))
        if every:  # views, not copies of every cell's centre
            ub = self._centres[:nc] @ q + qn * self._radius[:nc] - self._min_half[:nc]
        else:
            ub = self._centres[cids] @ q + qn * self._radius[cids] - self._min_half[cids]
        ub += BOUND_MARGIN * (1 + qn)
        order = np.argsort(-ub)
        best_s = np.empty(0, np.float32)
        best_r = np.empty(0, np.int64)
        kth = -np.inf
        for j in order:
            if ub[j] < kth:
                break
            c = self.cells[cids[j]]
            if c.n == 0:
                continue
            self.last_cells_read += 1
            rows = c.rows[:c.n]
            s = c.vecs[:c.n] @ q - c.half[:c.n]
            ok = self._alive[rows] if c.dead else None
            for col, code, eq in want:
                m = (self._meta[rows, col] == code) if eq else (self._meta[rows, col] != code)
                ok = m if ok is None else ok & m
            if ok is not None:
                s, rows = s[ok], rows[ok]
            if not len(s):
                continue
            if len(s) > k:
                top = np.argpartition(-s, k - 1)[:k]
                s, rows = s[top], rows[top]
            best_s, best_r = np.concatenate([best_s, s]), np.concatenate([best_r, rows])
            if len(best_s) > k:
                top = np.argpartition(-best_s, k - 1)[:k]
                best_s, best_r = best_s[top], best_r[top]
            if len(best_s) == k:
                kth = float(best_s.min())
        o = np.lexsort((best_r, -best_s))
        return [(self.payload[int(r)], max(0.0, qn * qn - 2.0 * float(s))) for s, r in zip(best_s[o], best_r[o])]


__all__ = ["VectorIndex", "VectorIndexConfig"]

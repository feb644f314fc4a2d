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
    """A cell: a fixed centre, a radius and min |v|² covering its members, and its slab of the arena
    (slots ``start .. start + cap``, the first ``n`` in use)."""

    __slots__ = ("key", "centre", "radius", "min_norm2", "start", "cap", "n", "dead")

    def __init__(self, key, centre: np.ndarray):
        self.key, self.centre = key, np.asarray(centre, np.float32)
        self.radius, self.min_norm2 = 0.0, math.inf
        self.start, self.cap, self.n, self.dead = 0, 0, 0, 0


class VectorIndex:
    """Args:
    dim: the vectors' width.
    config: cell sizes and clustering (``VectorIndexConfig``).

    Storage: one float32 arena of slots; each cell owns a contiguous slab of it (so a cell's scan is one matrix-vector
    product over a view), an unused slot has |v|²/2 = +inf (it can never score), and a full scan of the arena is one
    product too — the fallback when the bounds cannot prune (structureless vectors), so that case costs about what a
    flat scan costs. A cell that outgrows its slab moves to the arena's end (its old slots become holes); the arena
    is compacted when holes pass half of it.
    """

    def __init__(self, dim: int, config: VectorIndexConfig | None = None):
        self.dim, self.config = int(dim), config or VectorIndexConfig()
        self._rng = np.random.default_rng(self.config.seed)
        self.cells: list[_Cell] = []
        self.by_key: dict[tuple, list[int]] = {}  # (task, subtask) -> cell ids
        self._centres = np.empty((0, self.dim), np.float32)  # a cell's centre, row = cell id
        self._radius = np.empty(0, np.float32)
        self._min_half = np.empty(0, np.float32)
        self._vecs = np.empty((0, self.dim), np.float32)  # the arena
        self._half = np.empty(0, np.float32)
        self._slot_row = np.empty(0, np.int64)
        self._used = 0  # arena slots handed out to slabs
        self._holes = 0
        self._codes: dict[str, dict] = {"episode": {}, "partition": {}, "source": {}}
        self._row_cell = np.empty(0, np.int64)
        self._meta = np.empty((0, 3), np.int64)  # episode, partition, source codes
        self._alive = np.empty(0, bool)
        self.payload: list = []
        self._episode_rows: dict[int, list[int]] = {}
        self.n_alive = 0
        self.n_dead = 0  # removed rows still in some slab
        self.last_cells_read = 0  # cells the last search read (how well the bound pruned); -1: a full scan

    def __len__(self) -> int:
        return self.n_alive

    # ------------------------------------------------------------------ the arena

    def _slab(self, need: int) -> int:
        """Hand out ``need`` fresh slots at the arena's end; returns the first."""
        start = self._used
        end = start + need
        if end > len(self._half):
            cap = max(end, 2 * len(self._half), 64)
            self._vecs, self._half, self._slot_row = _grow(self._vecs, cap), _grow(self._half, cap), \
                _grow(self._slot_row, cap)
        self._vecs[start:end] = 0.0  # finite, so an unused slot scores exactly -inf
        self._half[start:end] = np.inf
        self._slot_row[start:end] = -1
        self._used = end
        return start

    def _move(self, c: _Cell, cap: int) -> None:
        """Give cell ``c`` a slab of ``cap`` slots at the arena's end (its rows copied, the old slots holes)."""
        start = self._slab(cap)
        old = slice(c.start, c.start + c.n)
        new = slice(start, start + c.n)
        self._vecs[new], self._half[new], self._slot_row[new] = self._vecs[old], self._half[old], \
            self._slot_row[old]
        self._half[c.start:c.start + c.cap] = np.inf
        self._slot_row[c.start:c.start + c.cap] = -1
        self._holes += c.cap
        c.start, c.cap = start, cap

    def _compact_arena(self) -> None:
        """Rewrite every cell's rows contiguously (slabs with a little room); linear time, no re-clustering."""
        vecs, half, slot_row = self._vecs, self._half, self._slot_row
        total = sum(c.n + max(4, c.n // 8) for c in self.cells)
        self._vecs, self._half, self._slot_row = (np.zeros((total, self.dim), np.float32),
                                                  np.full(total, np.inf, np.float32), np.full(total, -1, np.int64))
        at = 0
        for c in self.cells:
            cap = c.n + max(4, c.n // 8)
            self._vecs[at:at + c.n] = vecs[c.start:c.start + c.n]
            self._half[at:at + c.n] = half[c.start:c.start + c.n]
            self._slot_row[at:at + c.n] = slot_row[c.start:c.start + c.n]
            c.start, c.cap = at, cap
            at += cap
        self._used, self._holes = at, 0

    # ------------------------------------------------------------------ writes

    def _code(self, kind: str, value) -> int:
        codes = self._codes[kind]
        if value not in codes:
            codes[value] = len(codes)
        return codes[value]

    def _new_cell(self, key, centre: np.ndarray, cap: int) -> int:
        cid = len(self.cells)
        c = _Cell(key, centre)
        c.start, c.cap = self._slab(cap), cap
        self.cells.append(c)
        self.by_key.setdefault(key, []).append(cid)
        self._centres = _grow(self._centres, cid + 1)
        self._radius, self._min_half = _grow(self._radius, cid + 1), _grow(self._min_half, cid + 1)
        self._centres[cid], self._radius[cid], self._min_half[cid] = c.centre, 0.0, np.inf
        return cid

    def _fill(self, cid: int, vecs: np.ndarray, rows: np.ndarray) -> None:
        c = self.cells[cid]
        m = len(rows)
        if c.n + m > c.cap:
            self._move(c, max(2 * c.cap, c.n + m, 8))
        norm2 = np.einsum("ij,ij->i", vecs, vecs)
        at = slice(c.start + c.n, c.start + c.n + m)
        self._vecs[at], self._half[at], self._slot_row[at] = vecs, 0.5 * norm2, rows
        c.n += m
        c.radius = max(c.radius, float(np.sqrt(((vecs - c.centre) ** 2).sum(1)).max()))
        c.min_norm2 = min(c.min_norm2, float(norm2.min()))
        self._radius[cid], self._min_half[cid] = c.radius, 0.5 * c.min_norm2
        self._row_cell[rows] = cid

    def _keep(self, c: _Cell) -> None:
        """Drop a cell's removed rows from its slab (its radius and m stay valid: they only cover less)."""
        sl = slice(c.start, c.start + c.n)
        m = self._alive[self._slot_row[sl]]
        k = int(m.sum())
        self._vecs[c.start:c.start + k], self._half[c.start:c.start + k], self._slot_row[c.start:c.start + k] = \
            self._vecs[sl][m], self._half[sl][m], self._slot_row[sl][m]
        self._half[c.start + k:c.start + c.n] = np.inf
        self._slot_row[c.start + k:c.start + c.n] = -1
        self.n_dead -= c.n - k
        c.n, c.dead = k, 0

    def _cluster(self, key, vecs: np.ndarray, rows: np.ndarray) -> None:
        """New cells for a batch of one partition: recursive k-means down to ``cell_size`` rows a cell."""
        cfg = self.config
        stack = [np.arange(len(rows))]
        while stack:
            idx = stack.pop()
            if len(idx) <= cfg.cell_size:
                if len(idx):
                    x = vecs[idx]
                    self._fill(self._new_cell(key, x.mean(0), len(idx) + max(4, len(idx) // 8)), x, rows[idx])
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
        self._keep(c)
        sl = slice(c.start, c.start + c.n)
        vecs, rows = self._vecs[sl].copy(), self._slot_row[sl].copy()
        lab = _kmeans(vecs, 2, self.config.kmeans_iters, self._rng).astype(bool)
        if lab.all() or not lab.any():
            lab = np.arange(len(rows)) >= len(rows) // 2
        self._half[sl], self._slot_row[sl] = np.inf, -1
        c.n, c.centre = 0, vecs[~lab].mean(0).astype(np.float32)
        c.radius, c.min_norm2 = 0.0, math.inf
        self._centres[cid] = c.centre
        self._fill(cid, vecs[~lab], rows[~lab])
        self._fill(self._new_cell(c.key, vecs[lab].mean(0), int(lab.sum()) * 2), vecs[lab], rows[lab])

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
            if not cids or len(idx) >= self.config.min_batch_cluster:  # a new partition, or a big batch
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
        if self._holes > max(1024, self._used // 2):
            self._compact_arena()

    def remove_episode(self, episode) -> int:
        """Remove every row of ``episode``; returns how many were alive."""
        code = self._codes["episode"].get(episode)
        if code is None:
            return 0
        rows = np.array([r for r in self._episode_rows.pop(code, []) if self._alive[r]], np.int64)
        if not len(rows):
            return 0
        self._alive[rows] = False
        self.n_alive -= len(rows)
        self.n_dead += len(rows)
        cells, counts = np.unique(self._row_cell[rows], return_counts=True)
        for cid, m in zip(cells.tolist(), counts.tolist()):
            c = self.cells[cid]
            c.dead += m
            if 2 * c.dead >= c.n:
                self._keep(c)
        return len(rows)

    # ------------------------------------------------------------------ reads

    def _cells_for(self, task, subtask) -> list[int]:
        return [cid for key, cids in self.by_key.items()
                if (task is None or key[0] == task) and (subtask is None or key[1] == subtask) for cid in cids]

    def _row_masks(self, rows: np.ndarray, want: list, dead: bool) -> np.ndarray | None:
        ok = self._alive[rows] if dead else None
        for col, code, eq in want:
            m = (self._meta[rows, col] == code) if eq else (self._meta[rows, col] != code)
            ok = m if ok is None else ok & m
        return ok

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
        want = []  # (meta column, code, equal?) masks on a cell's rows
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
        dead = self.n_dead > 0
        for step, j in enumerate(order):
            if ub[j] < kth:
                break
            if every and step == 1 and len(order) > 16 and (ub >= kth).sum() > len(order) // 4:
                return self._full_scan(q, qn, k, want, dead)  # the bound will not prune: one product instead
            c = self.cells[cids[j]]
            if c.n == 0:
                continue
            self.last_cells_read += 1
            sl = slice(c.start, c.start + c.n)
            rows = self._slot_row[sl]
            s = self._vecs[sl] @ q - self._half[sl]
            ok = self._row_masks(rows, want, dead and c.dead > 0)
            if ok is not None:
                s, rows = s[ok], rows[ok]
            if not len(s):
                continue
            best_s, best_r = np.concatenate([best_s, s]), np.concatenate([best_r, rows])
            if len(best_s) > k:
                top = np.argpartition(-best_s, k - 1)[:k]
                best_s, best_r = best_s[top], best_r[top]
            if len(best_s) == k:
                kth = float(best_s.min())
        return self._answer(best_s, best_r, qn)

    def _full_scan(self, q, qn, k, want, dead) -> list[tuple]:
        self.last_cells_read = -1
        s = self._vecs[:self._used] @ q - self._half[:self._used]  # unused slots score -inf
        if want or dead:
            live = np.nonzero(s > -np.inf)[0]
            ok = self._row_masks(self._slot_row[live], want, dead)
            s[live[~ok]] = -np.inf
        top = np.argpartition(-s, min(k, len(s)) - 1)[:k]
        top = top[s[top] > -np.inf]
        return self._answer(s[top], self._slot_row[top], qn)

    def _answer(self, best_s, best_r, qn) -> list[tuple]:
        o = np.lexsort((best_r, -best_s))
        return [(self.payload[int(r)], max(0.0, qn * qn - 2.0 * float(s))) for s, r in zip(best_s[o], best_r[o])]


__all__ = ["VectorIndex", "VectorIndexConfig"]

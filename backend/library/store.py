"""The demonstration library: an embedded LanceDB database on local disk (no service), one row per micro-demo.

    lib = Library(LibraryConfig(data_dir="data"))        # <data_dir>/library/{lance,frames}
    lib.add_episode(episode, demos)                     # all of its micro-demos appear, or none
    page, total = lib.list_demos(task="SingleArmGrasp", subtask="grasp_cube", offset=0, limit=50)
    lib.relabel("ep-1", {1: {"instruction": "grasp the cube gently"}})
    lib.delete_episode("ep-1")
    lib.history()                                       # one entry per operation, with the table versions

Atomicity: a commit log (``commit_log.py``): every operation writes ``demos``, then ``episodes``, then appends one
``history`` row naming the table versions it produced; readers see the tables at the versions of the last history
row, and a writer rolls back whatever a killed writer left past it. ``Library`` builds its writes and reads on
``CommitLog``; input checks are in ``validation.py``, read helpers in ``query.py``, errors in ``errors.py``.

Vectors: ``vector`` is a nullable ``fixed_size_list<float32>[vector_dim]`` (null until a retriever calls
``set_vectors``); LanceDB's vector search skips null rows, so there is no sentinel.

The library's public names are importable from ``backend.library`` (its ``__init__``); this module holds ``Library``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from backend.library import episode_files
from backend.library.commit_log import CommitLog, pause_point
from backend.library.default_builder import default_to_microdemos
from backend.library.errors import DuplicateEpisode, InvalidEpisode, NotFound
from backend.library.query import Filters, count_by, disk_usage, fetch_episode_row, page, select
from backend.library.schema import EpisodeData, MicroDemo
from backend.library.table_schema import (
    EPISODE_SUMMARY_COLUMNS, EPISODES_SCHEMA, SUMMARY_COLUMNS, demo_rows, demos_schema, episode_row, row_to_demo,
    rows_to_spans, spans_to_rows, sql_str,
)
from backend.library.images import thumbnails
from backend.library.live_index import LiveIndex
from backend.library.validation import validate_demos, validate_episode
from sim.constants import ACTION_DIM

log = logging.getLogger(__name__)


@dataclass
class AddResult:
    episode_id: str
    n_demos: int
    seq: int  # history entry of the add
    dataset_path: str | None = None
    n_vectors: int = 0  # micro-demos embedded on insert (0: no embedder installed, or it failed: see the log)


class Library(CommitLog):
    """Args:
    config: where and how (``LibraryConfig``); None: defaults (data dir from ``$ICIVLA_DATA_DIR`` or ./data).

    Embed on insert: whoever loads a retriever installs ``set_embedder(fn)``, ``fn(demos) -> (n, vector_dim)``
    vectors; ``add_episode`` then writes each micro-demo's vector in the same commit as the micro-demo itself, so an
    added item is searchable at once. The library never imports the retriever: it only calls what it was given.
    """

    embedder: Callable[[list[MicroDemo]], np.ndarray] | None = None

    def __init__(self, config=None):
        super().__init__(config)
        self.live_index = LiveIndex(self.config.vector_dim)  # what ``search`` reads (backend/library/live_index.py)

    def set_embedder(self, embedder: Callable[[list[MicroDemo]], np.ndarray] | None) -> None:
        """Install (or with None remove) the embed-on-insert hook."""
        if embedder is not None and not callable(embedder):
            raise TypeError(f"embedder must be callable (demos -> vectors), got {type(embedder).__name__}")
        self.embedder = embedder

    def _embed(self, demos: list[MicroDemo]) -> np.ndarray | None:
        """The installed embedder's vectors for ``demos``; None (logged) when none is installed or it fails, so a
        broken retriever never loses an episode (its items are embedded later by ``icivla retriever index
        --only-missing``)."""
        fn = self.embedder
        if fn is None or not demos:
            return None
        try:
            vecs = np.asarray(fn(demos), np.float32)
        except Exception:
            log.exception("embed-on-insert failed; the episode is added without vectors")
            return None
        if vecs.shape != (len(demos), self.config.vector_dim) or not np.isfinite(vecs).all():
            log.error("embed-on-insert: got vectors of shape %s (finite: %s), want (%d, %d); added without vectors",
                      vecs.shape, bool(np.isfinite(vecs).all()), len(demos), self.config.vector_dim)
            return None
        return vecs

    # ---------------------------------------------------------------- writes

    def add_episode(self, episode: EpisodeData, demos: list[MicroDemo] | None = None, *,
                    dataset_path: str | None = None, episode_index: int | None = None,
                    to_microdemos: Callable[[EpisodeData], list[MicroDemo]] | None = None) -> AddResult:
        """Add an episode and all its micro-demos atomically.

        Args:
            demos: its micro-demos (None: ``to_microdemos(episode)``; default ``default_to_microdemos``).
            dataset_path / episode_index: where the episode's frames already live (a LeRobot v3 dataset, relative to
                the data dir or absolute). None: the library keeps the frames itself if ``config.keep_frames``.
        Raises:
            InvalidEpisode, DuplicateEpisode (an episode with this id is already in the library).
        """
        validate_episode(episode)
        if demos is None:
            demos = (to_microdemos or default_to_microdemos(self.data_dir))(episode)
        validate_demos(episode, demos)
        thumbs = [thumbnails(d.images, self.config.thumb_max_side) for d in demos]
        vectors = self._embed(demos)  # outside the lock: the encoder may take a while
        with self._write_lock():
            head = self._recover()
            if self._episodes.count_rows(f"episode_id = {sql_str(episode.episode_id)}"):
                raise DuplicateEpisode(f"episode {episode.episode_id!r} is already in the library")
            seq = head["seq"] + 1
            fmt = episode_files.LEROBOT if dataset_path is not None else None
            frames = None
            if dataset_path is None and self.config.keep_frames:
                frames = self.frames_dir / episode_files.frames_name(episode.episode_id)
                dataset_path, fmt, episode_index = str(frames.relative_to(self.data_dir)), episode_files.NPZ, None
            # Both tables' rows are built (and type-checked by pyarrow) before the first byte is written.
            demo_table = demo_rows(demos, thumbs, seq, self.config.vector_dim, dataset_path, episode_index, vectors)
            episode_table = episode_row(episode, len(demos), seq, dataset_path, fmt, episode_index)
            if frames is not None:
                episode_files.save_npz(episode, frames)
            if demos:  # one add = one new version of the demos table, holding all of this episode's micro-demos
                self._demos.add(demo_table)
            pause_point("after_demos")
            self._episodes.add(episode_table)
            pause_point("after_episode")
            self._commit(seq, "add", episode.episode_id, f"{len(demos)} micro-demos, {episode.length} frames")
        self._maybe_compact()
        return AddResult(episode.episode_id, len(demos), seq, dataset_path, 0 if vectors is None else len(demos))

    def relabel(self, episode_id: str, subtasks: dict[int, dict] | None = None,
                instruction: str | None = None) -> dict:
        """Change subtask names/instructions (and/or the global instruction) of an episode and of its micro-demos.

        Args:
            subtasks: subtask index → {"name": ..., "instruction": ...} (either key may be left out).
        Returns the updated episode row.
        """
        subtasks = subtasks or {}
        if not subtasks and instruction is None:
            raise InvalidEpisode("nothing to relabel: give subtask changes or an instruction")
        with self._write_lock():
            head = self._recover()
            row = fetch_episode_row(self._episodes, episode_id)
            spans = rows_to_spans(row["subtasks"])
            notes, updates = [], []  # validate everything before the first write
            for idx, change in sorted(subtasks.items()):
                if not 0 <= idx < len(spans):
                    raise InvalidEpisode(f"subtask index {idx} out of range: episode {episode_id!r} has "
                                         f"{len(spans)} subtasks")
                unknown = set(change) - {"name", "instruction"}
                if unknown:
                    raise InvalidEpisode(f"subtask {idx}: unknown fields {sorted(unknown)}")
                values = {}
                for key, col in (("name", "subtask_name"), ("instruction", "subtask_instruction")):
                    new = change.get(key)
                    if new is not None and new != getattr(spans[idx], key):
                        if not new.strip():
                            raise InvalidEpisode(f"subtask {idx}: {key} must not be empty")
                        notes.append(f"subtask {idx} {key}: {getattr(spans[idx], key)!r} -> {new!r}")
                        setattr(spans[idx], key, new)
                        values[col] = new
                if values:
                    updates.append((f"episode_id = {sql_str(episode_id)} AND subtask_index = {idx}", values))
            if instruction is not None and instruction != row["instruction"]:
                if not instruction.strip():
                    raise InvalidEpisode("instruction must not be empty")
                notes.append(f"instruction: {row['instruction']!r} -> {instruction!r}")
                updates.append((f"episode_id = {sql_str(episode_id)}", {"global_instruction": instruction}))
                row["instruction"] = instruction
            if not notes:
                return row
            for where, values in updates:
                self._demos.update(where=where, values=values)
            pause_point("after_relabel_demos")
            row["subtasks"] = spans_to_rows(spans)
            self._episodes.merge_insert("episode_id").when_matched_update_all().execute(
                pa.Table.from_pylist([row], schema=EPISODES_SCHEMA))
            self._commit(head["seq"] + 1, "relabel", episode_id, "; ".join(notes))
        return row

    def delete_episode(self, episode_id: str) -> int:
        """Delete an episode, its micro-demos and its kept frames. Returns the number of micro-demos deleted."""
        with self._write_lock():
            head = self._recover()
            row = fetch_episode_row(self._episodes, episode_id)
            where = f"episode_id = {sql_str(episode_id)}"
            n = self._demos.count_rows(where)
            self._demos.delete(where)
            pause_point("after_delete_demos")
            self._episodes.delete(where)
            self._commit(head["seq"] + 1, "delete", episode_id, f"{n} micro-demos")
            if row["dataset_format"] == episode_files.NPZ and row["dataset_path"]:
                (self.data_dir / row["dataset_path"]).unlink(missing_ok=True)
        self._maybe_compact()
        return n

    def set_vectors(self, demo_ids: list[str], vectors: np.ndarray, note: str = "") -> int:
        """Store the retriever's embeddings (n, vector_dim) for committed micro-demos, in one commit."""
        vectors = np.asarray(vectors, np.float32)
        if vectors.shape != (len(demo_ids), self.config.vector_dim):
            raise ValueError(f"vectors: expected shape ({len(demo_ids)}, {self.config.vector_dim}), "
                             f"got {vectors.shape}")
        if not np.isfinite(vectors).all():
            raise ValueError("vectors: non-finite values")
        if len(set(demo_ids)) != len(demo_ids):
            raise ValueError("demo_ids: duplicates")
        if not demo_ids:
            return 0
        with self._write_lock():
            head = self._recover()
            known = set(select(self._demos, ["demo_id"], None)["demo_id"].to_pylist())
            missing = [d for d in demo_ids if d not in known]
            if missing:
                raise NotFound(f"unknown micro-demos: {missing[:5]}{' …' if len(missing) > 5 else ''}")
            data = pa.table({"demo_id": pa.array(demo_ids, pa.string()),
                             "vector": pa.FixedSizeListArray.from_arrays(pa.array(vectors.reshape(-1)),
                                                                         self.config.vector_dim)})
            self._demos.merge_insert("demo_id").when_matched_update_all().execute(data)
            seq = self._commit(head["seq"] + 1, "set_vectors", None, note or f"{len(demo_ids)} vectors")
            self.live_index.note_vectors(seq, demo_ids)  # so the search index re-reads only these
        return len(demo_ids)

    # ---------------------------------------------------------------- reads (all from the committed snapshot)

    def list_demos(self, *, task: str | None = None, subtask: str | None = None, partition: str | None = None,
                   source: str | None = None, episode_id: str | None = None, offset: int = 0,
                   limit: int = 50) -> tuple[list[dict], int]:
        """One page of micro-demo summaries (no images, arrays or vectors) in add order, and the total count."""
        where = Filters(task, subtask, partition, source, episode_id).where()
        columns = {c: c for c in SUMMARY_COLUMNS} | {"has_vector": "vector IS NOT NULL"}
        return page(self.snapshot().demos, where, ["added_seq", "subtask_index", "start", "demo_id"], columns,
                          offset, limit)

    def get_demo(self, demo_id: str, images: bool = False) -> dict:
        """One micro-demo as a dict: summary + proprio, actions (k, 14), waypoints (k, 2, 3) as arrays, thumbnails
        {camera: JPEG bytes} (+ full ``images`` if asked)."""
        cols = SUMMARY_COLUMNS + ["proprio", "actions", "waypoints", "thumbnails"] + (["images"] if images else [])
        columns = {c: c for c in cols} | {"has_vector": "vector IS NOT NULL"}
        rows = select(self.snapshot().demos, columns, f"demo_id = {sql_str(demo_id)}").to_pylist()
        if not rows:
            raise NotFound(f"micro-demo {demo_id!r} not found")
        r = rows[0]
        k = r["horizon"]
        r["proprio"] = np.asarray(r["proprio"], np.float32)
        r["actions"] = np.asarray(r["actions"], np.float32).reshape(k, ACTION_DIM)
        r["waypoints"] = np.asarray(r["waypoints"], np.float32).reshape(k, 2, 3)
        r["thumbnails"] = {im["camera"]: im["jpeg"] for im in r["thumbnails"] or []}
        if images:
            r["images"] = {im["camera"]: im["jpeg"] for im in r["images"] or []}
        return r

    def image(self, demo_id: str, camera: str, full: bool = False) -> bytes:
        """A micro-demo's thumbnail (or full image) of ``camera`` as JPEG bytes."""
        col = "images" if full else "thumbnails"
        rows = select(self.snapshot().demos, [col], f"demo_id = {sql_str(demo_id)}").to_pylist()
        if not rows:
            raise NotFound(f"micro-demo {demo_id!r} not found")
        for im in rows[0][col] or []:
            if im["camera"] == camera:
                return im["jpeg"]
        cams = [im["camera"] for im in rows[0][col] or []]
        raise NotFound(f"micro-demo {demo_id!r} has no {camera!r} image (cameras: {cams})")

    def demos(self, *, task: str | None = None, subtask: str | None = None, partition: str | None = None,
              source: str | None = None, episode_id: str | None = None) -> list[MicroDemo]:
        """All matching micro-demos as ``MicroDemo`` records (with images), in add order — for the retriever."""
        where = Filters(task, subtask, partition, source, episode_id).where()
        table = select(self.snapshot().demos, [c for c in demos_schema(1).names if c not in
                                                     ("vector", "thumbnails")], where)
        rows = table.to_pylist()
        rows.sort(key=lambda r: (r["added_seq"], r["subtask_index"], r["start"], r["demo_id"]))
        return [row_to_demo(r) for r in rows]

    def vectors(self, demo_ids: list[str] | None = None) -> dict[str, np.ndarray | None]:
        """demo_id → its vector (None where none was set)."""
        where = None if demo_ids is None else "demo_id IN (" + ", ".join(sql_str(d) for d in demo_ids) + ")"
        if demo_ids is not None and not demo_ids:
            return {}
        t = select(self.snapshot().demos, ["demo_id", "vector"], where)
        return {d: None if v is None else np.asarray(v, np.float32)
                for d, v in zip(t["demo_id"].to_pylist(), t["vector"].to_pylist())}

    def search(self, vector: np.ndarray, k: int = 5, *, task: str | None = None, subtask: str | None = None,
               partition: str | None = None, source: str | None = None,
               exclude_episode: str | None = None) -> list[dict]:
        """The ``k`` nearest micro-demos with a vector (squared L2 in ``_distance``), as summaries, nearest first.

        Exact, from the in-memory ``LiveIndex`` (partitioned by task and subtask, branch and bound over small
        cells: ``vector_index.py``), which follows every commit: an item added a moment ago is found, a deleted
        one is not, and nothing is rebuilt."""
        vector = np.asarray(vector, np.float32).reshape(-1)
        if vector.shape != (self.config.vector_dim,):
            raise ValueError(f"vector must have {self.config.vector_dim} values, got {vector.shape[0]}")
        with self.live_index.at(self) as index:
            hits = index.search(vector, k, task=task, subtask=subtask, partition=partition, source=source,
                                exclude_episode=exclude_episode)
        return [{**row, "_distance": dist} for row, dist in hits]

    def list_episodes(self, *, task: str | None = None, partition: str | None = None, source: str | None = None,
                      offset: int = 0, limit: int = 50) -> tuple[list[dict], int]:
        where = Filters(task=task, partition=partition, source=source).where()
        return page(self.snapshot().episodes, where, ["added_seq", "episode_id"], EPISODE_SUMMARY_COLUMNS,
                          offset, limit)

    def get_episode(self, episode_id: str) -> dict:
        return fetch_episode_row(self.snapshot().episodes, episode_id)

    def has_episode(self, episode_id: str) -> bool:
        return self.snapshot().episodes.count_rows(f"episode_id = {sql_str(episode_id)}") > 0

    def load_episode(self, episode_id: str) -> EpisodeData:
        """The full episode (frames), from the kept frames or the dataset the library points at."""
        row = self.get_episode(episode_id)
        if not row["dataset_path"]:
            raise NotFound(f"episode {episode_id!r}: its frames were not kept")
        ep = episode_files.load(self.data_dir, row["dataset_path"], row["dataset_format"], row["episode_index"])
        # the library's labels win (they may have been relabelled since the frames were written)
        ep.episode_id, ep.instruction = row["episode_id"], row["instruction"]
        ep.subtasks = rows_to_spans(row["subtasks"])
        return ep

    def counts(self) -> tuple[int, int]:
        """(committed micro-demos, committed episodes)."""
        snap = self.snapshot()
        return snap.demos.count_rows(), snap.episodes.count_rows()

    def stats(self) -> dict:
        """Counts by partition, task and subtask (micro-demos and episodes), vectors set, size on disk [bytes]."""
        snap = self.snapshot()
        d = select(snap.demos, {"partition": "partition", "task": "task", "subtask_name": "subtask_name",
                                      "has_vector": "vector IS NOT NULL"}, None)
        e = select(snap.episodes, ["partition", "task"], None)
        return {
            "n_demos": d.num_rows, "n_episodes": e.num_rows,
            "n_vectors": int(pc.sum(d["has_vector"]).as_py() or 0) if d.num_rows else 0,
            "demos_by_partition": count_by(d, ["partition"]), "demos_by_task": count_by(d, ["task"]),
            "demos_by_subtask": count_by(d, ["task", "subtask_name"]),
            "episodes_by_partition": count_by(e, ["partition"]), "episodes_by_task": count_by(e, ["task"]),
            "size_bytes": disk_usage(self.root), "frames_bytes": disk_usage(self.frames_dir), "version": snap.seq,
        }

    def export_lerobot(self, out_dir: str | Path, *, episode_ids: list[str] | None = None,
                       partition: str | None = None, task: str | None = None,
                       overwrite: bool = False) -> tuple[Path, list[str]]:
        """Write the chosen episodes (default: all) as one LeRobot v3 dataset (``library_export.export_lerobot``)."""
        from backend.library.library_export import export_lerobot

        return export_lerobot(self, out_dir, episode_ids=episode_ids, partition=partition, task=task,
                              overwrite=overwrite)


__all__ = ["AddResult", "Library"]

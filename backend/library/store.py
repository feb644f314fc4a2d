"""The demonstration library: an embedded LanceDB database on local disk (no service), one row per micro-demo.

    lib = Library(LibraryConfig(data_dir="data"))        # <data_dir>/library/{lance,frames}
    lib.add_episode(episode, demos)                     # all of its micro-demos appear, or none
    page, total = lib.list_demos(task="SingleArmGrasp", subtask="grasp_cube", offset=0, limit=50)
    lib.relabel("ep-1", {1: {"instruction": "grasp the cube gently"}})
    lib.delete_episode("ep-1")
    lib.history()                                       # one entry per operation, with the table versions

Atomicity: a commit log. Three tables — ``demos``, ``episodes`` and ``history`` (``table_schema.py``). Every LanceDB
write makes a new table version; an operation writes ``demos`` (one ``add`` of all of an episode's micro-demos = one
version), then ``episodes``, then appends one ``history`` row naming the two table versions it produced. That append
is the commit point. Readers open ``demos`` and ``episodes`` *at the versions of the last history row*, so they see
a consistent snapshot of both tables and never a write that was not committed (a process killed between the writes
leaves versions past the head that nobody reads). Writers hold an exclusive ``flock`` on ``<library>/.write.lock``
(released by the kernel when a process dies); before writing — and on open, when the lock is free — a writer rolls
any table whose latest version is past the head back to the head's version (``restore``), logs a ``recover`` entry,
and deletes kept-frame files no committed episode points at. The same scheme makes relabel and delete (two table
writes each) atomic.

Vectors: ``vector`` is a nullable ``fixed_size_list<float32>[vector_dim]`` (null until a retriever calls
``set_vectors``); LanceDB's vector search skips null rows, so there is no sentinel.

Test hook: with ``ICIVLA_LIBRARY_PAUSE_AT=<point>`` a writer that reaches ``<point>`` (``after_demos``,
``after_episode``, ``after_relabel_demos``, ``after_delete_demos``) touches ``$ICIVLA_LIBRARY_PAUSE_FILE`` and sleeps,
so a test can SIGKILL it there.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import re
import threading
import time
from dataclasses import dataclass, field
from datetime import timedelta
from pathlib import Path
from typing import Callable, Iterator

import lancedb
import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from backend.library import episode_files
from backend.library.schema import PARTITIONS, SOURCES, EpisodeData, MicroDemo
from backend.library.table_schema import (
    DEMOS, EPISODE_SUMMARY_COLUMNS, EPISODES, EPISODES_SCHEMA, HISTORY, HISTORY_SCHEMA, SUMMARY_COLUMNS, demo_rows,
    demos_schema, episode_row, now_utc, row_to_demo, rows_to_spans, spans_to_rows, sql_str,
)
from backend.library.thumbnails import THUMB_MAX_SIDE, thumbnails

EPISODE_ID_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,127}$")
PAUSE_ENV, PAUSE_FILE_ENV = "ICIVLA_LIBRARY_PAUSE_AT", "ICIVLA_LIBRARY_PAUSE_FILE"


class LibraryError(Exception):
    """Base of the library's errors."""


class NotFound(LibraryError, KeyError):
    def __str__(self) -> str:  # KeyError would repr() the message
        return str(self.args[0]) if self.args else ""


class DuplicateEpisode(LibraryError):
    pass


class InvalidEpisode(LibraryError, ValueError):
    pass


def default_data_dir() -> Path:
    """``$ICIVLA_DATA_DIR`` or ``./data``."""
    return Path(os.environ.get("ICIVLA_DATA_DIR") or "data")


@dataclass
class LibraryConfig:
    """Args:
    data_dir: root of generated data (None: ``$ICIVLA_DATA_DIR`` or ``./data``); the library lives in
        ``<data_dir>/library``, exports in ``<data_dir>/exports``.
    vector_dim: width of the retriever's embedding column; fixed when the table is created (reopening with another
        width raises).
    thumb_max_side: [px] longest side of the UI thumbnails.
    keep_frames: keep each added episode's frames (``<library>/frames/<id>.npz``) unless the caller points at a
        dataset that already holds them; needed to export the episode later.
    compact_every: compact the tables (merge the one-file-per-add fragments) once the micro-demo table has more
        than this many fragments; 0: never.
    """

    data_dir: str | Path | None = None
    vector_dim: int = 256
    thumb_max_side: int = THUMB_MAX_SIDE
    keep_frames: bool = True
    compact_every: int = 32  # ~0.5 s for 6k micro-demos; a listing over 57 fragments took ~3x one over 1

    def __post_init__(self):
        self.data_dir = Path(self.data_dir) if self.data_dir is not None else default_data_dir()
        if not 1 <= self.vector_dim <= 65536:
            raise ValueError(f"vector_dim must be in 1..65536, got {self.vector_dim}")
        if self.thumb_max_side < 8:
            raise ValueError(f"thumb_max_side must be >= 8 px, got {self.thumb_max_side}")
        if self.compact_every < 0:
            raise ValueError(f"compact_every must be >= 0, got {self.compact_every}")


@dataclass(frozen=True)
class Snapshot:
    """The committed state readers see: both tables pinned at the versions of history entry ``seq``."""

    seq: int
    demos: object  # LanceTable, read-only (checked out at a version)
    episodes: object


@dataclass
class AddResult:
    episode_id: str
    n_demos: int
    seq: int  # history entry of the add
    dataset_path: str | None = None


@dataclass
class _Filters:
    task: str | None = None
    subtask: str | None = None
    partition: str | None = None
    source: str | None = None
    episode_id: str | None = None
    extra: list[str] = field(default_factory=list)

    def where(self, subtask_col: str = "subtask_name") -> str | None:
        parts = [f"{col} = {sql_str(v)}" for col, v in (
            ("task", self.task), (subtask_col, self.subtask), ("partition", self.partition),
            ("source", self.source), ("episode_id", self.episode_id)) if v is not None]
        parts += self.extra
        return " AND ".join(parts) or None


def validate_episode(ep: EpisodeData) -> None:
    """Checks beyond ``EpisodeData.__post_init__``: id, array shapes, subtask spans inside [0, T) and ordered."""
    if not EPISODE_ID_RE.match(ep.episode_id or ""):
        raise InvalidEpisode(f"episode_id {ep.episode_id!r}: expected 1-128 characters [A-Za-z0-9._-], "
                             "starting with a letter or digit")
    t = ep.length
    for name, arr, shape in (("actions", ep.actions, (t, 14)), ("proprio", ep.proprio, (t, 14)),
                             ("gripper_pos", ep.gripper_pos, (t, 2, 3)), ("executed", ep.executed, (t, 14))):
        if arr is not None and tuple(np.shape(arr)) != shape:
            raise InvalidEpisode(f"{name}: expected shape {_shape_text(shape)}, got {tuple(np.shape(arr))}")
    prev_end = 0
    for i, s in enumerate(ep.subtasks):
        if not (0 <= s.start < s.end <= t):
            raise InvalidEpisode(f"subtasks[{i}] ({s.name!r}): span [{s.start}, {s.end}) must satisfy "
                                 f"0 <= start < end <= T = {t}")
        if s.start < prev_end:
            raise InvalidEpisode(f"subtasks[{i}] ({s.name!r}): starts at {s.start}, before the previous subtask "
                                 f"ends ({prev_end}); spans must be ordered and must not overlap")
        prev_end = s.end


def _shape_text(shape: tuple) -> str:
    return "(T, " + ", ".join(str(d) for d in shape[1:]) + ")"


def _validate_demos(ep: EpisodeData, demos: list[MicroDemo]) -> None:
    seen = set()
    for d in demos:
        if d.episode_id != ep.episode_id:
            raise InvalidEpisode(f"micro-demo {d.demo_id!r} belongs to episode {d.episode_id!r}, not {ep.episode_id!r}")
        if d.demo_id in seen:
            raise InvalidEpisode(f"duplicate micro-demo id {d.demo_id!r}")
        seen.add(d.demo_id)
        if not 0 <= d.subtask_index < len(ep.subtasks):
            raise InvalidEpisode(f"micro-demo {d.demo_id!r}: subtask_index {d.subtask_index} out of range")
        k = len(d.actions)
        if np.shape(d.actions) != (k, 14) or np.shape(d.waypoints) != (k, 2, 3) or np.shape(d.proprio) != (14,):
            raise InvalidEpisode(f"micro-demo {d.demo_id!r}: expected actions (k, 14), waypoints (k, 2, 3), proprio "
                                 f"(14,); got {np.shape(d.actions)}, {np.shape(d.waypoints)}, {np.shape(d.proprio)}")


NORM_STATS_FILE, WORKSPACE_FILE = "norm_stats.json", "workspace.json"


class BuilderUnavailable(LibraryError):
    """No micro-demo builder: the training split's statistics are not in the library yet."""


def default_to_microdemos(data_dir: str | Path) -> Callable[[EpisodeData], list[MicroDemo]]:
    """``MicroDemoBuilder.from_episode`` with the training split's action statistics and workspace bounds, read from
    ``<data_dir>/library/norm_stats.json`` (``models.text_actions.NormStats``) and ``.../workspace.json``
    (``backend.library.workspace.WorkspaceBounds``), with the default ``MicroDemoConfig``."""
    from backend.library.microdemo import MicroDemoBuilder, MicroDemoConfig
    from backend.library.workspace import WorkspaceBounds
    from models.text_actions import NormStats

    root = Path(data_dir) / "library"
    missing = [str(root / f) for f in (NORM_STATS_FILE, WORKSPACE_FILE) if not (root / f).is_file()]
    if missing:
        raise BuilderUnavailable(f"cannot cut micro-demos: missing {', '.join(missing)} (fit them on the "
                                 "training split first)")
    builder = MicroDemoBuilder(MicroDemoConfig(), NormStats.load(root / NORM_STATS_FILE),
                               WorkspaceBounds.load(root / WORKSPACE_FILE))
    return builder.from_episode


def _pause_point(name: str) -> None:
    if os.environ.get(PAUSE_ENV) == name:
        marker = os.environ.get(PAUSE_FILE_ENV)
        if marker:
            Path(marker).write_text(str(os.getpid()))
        while True:
            time.sleep(3600)


class Library:
    """Args:
    config: where and how (``LibraryConfig``); None: defaults (data dir from ``$ICIVLA_DATA_DIR`` or ./data).
    """

    def __init__(self, config: LibraryConfig | None = None):
        self.config = config or LibraryConfig()
        self.data_dir: Path = self.config.data_dir
        self.root = self.data_dir / "library"
        self.frames_dir = self.root / "frames"
        self.root.mkdir(parents=True, exist_ok=True)
        self._db = lancedb.connect(str(self.root / "lance"), read_consistency_interval=timedelta(0))
        self._lock_path = self.root / ".write.lock"
        self._thread_lock = threading.RLock()
        self._lock_depth = 0
        self._lock_fd: int | None = None
        self._snap_lock = threading.Lock()
        self._snap: Snapshot | None = None
        if self._tables_exist():
            self._open_tables()
            with self._write_lock(blocking=False) as got:  # another process mid-write: leave its tables alone
                if got:
                    self._recover()
        else:
            with self._write_lock():
                self._create_tables()

    # ---------------------------------------------------------------- locking, tables, commit log

    @contextlib.contextmanager
    def _write_lock(self, blocking: bool = True) -> Iterator[bool]:
        """One writer at a time, across threads (RLock) and processes (flock, freed by the kernel on death)."""
        if not self._thread_lock.acquire(blocking=blocking):
            yield False
            return
        try:
            if self._lock_depth == 0:
                fd = os.open(self._lock_path, os.O_RDWR | os.O_CREAT, 0o644)
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | (0 if blocking else fcntl.LOCK_NB))
                except BlockingIOError:
                    os.close(fd)
                    yield False
                    return
                self._lock_fd = fd
            self._lock_depth += 1
            try:
                yield True
            finally:
                self._lock_depth -= 1
                if self._lock_depth == 0:
                    fcntl.flock(self._lock_fd, fcntl.LOCK_UN)
                    os.close(self._lock_fd)
                    self._lock_fd = None
        finally:
            self._thread_lock.release()

    def _table_names(self) -> set[str]:
        return set(self._db.list_tables().tables)

    def _tables_exist(self) -> bool:
        return {DEMOS, EPISODES, HISTORY} <= self._table_names() and self._db.open_table(HISTORY).count_rows() > 0

    def _create_tables(self) -> None:
        if self._tables_exist():  # another process created them while we waited for the lock
            self._open_tables()
            return
        # A process killed during creation leaves some of these behind; nothing was committed, so start over.
        names = self._table_names()

        def create(name: str, schema: pa.Schema):
            return self._db.create_table(name, schema=schema, mode="overwrite" if name in names else "create")

        self._demos = create(DEMOS, demos_schema(self.config.vector_dim))
        self._episodes = create(EPISODES, EPISODES_SCHEMA)
        self._history = create(HISTORY, HISTORY_SCHEMA)
        self._commit(0, "create", None, f"vector_dim={self.config.vector_dim}")

    def _open_tables(self) -> None:
        self._demos = self._db.open_table(DEMOS)
        self._episodes = self._db.open_table(EPISODES)
        self._history = self._db.open_table(HISTORY)
        dim = self._demos.schema.field("vector").type.list_size
        if dim != self.config.vector_dim:
            raise LibraryError(f"{self.root}: the library was created with vector_dim={dim}, "
                               f"config asks for {self.config.vector_dim}")

    def _head(self) -> dict:
        """The last history entry (the commit log is append-only, so it is the last row)."""
        n = self._history.count_rows()
        return self._history.take_offsets([n - 1]).to_arrow().to_pylist()[0]

    def _commit(self, seq: int, op: str, episode_id: str | None, note: str) -> int:
        self._history.add(pa.Table.from_pylist([{
            "seq": seq, "at": now_utc(), "op": op, "episode_id": episode_id, "note": note,
            "demos_version": self._demos.version, "episodes_version": self._episodes.version,
            "n_demos": self._demos.count_rows(), "n_episodes": self._episodes.count_rows(),
        }], schema=HISTORY_SCHEMA))
        return seq

    def _recover(self) -> dict:
        """Under the write lock: roll tables written past the head back to it; return the (new) head."""
        head = self._head()
        rolled = []
        for name, table, version in ((DEMOS, self._demos, head["demos_version"]),
                                     (EPISODES, self._episodes, head["episodes_version"])):
            table.checkout_latest()
            if table.version != version:
                latest = table.version
                table.checkout(version)
                table.restore()  # a new latest version whose data equals the head's
                rolled.append(f"{name} v{latest} -> v{version} (now v{table.version})")
        if rolled:
            self._commit(head["seq"] + 1, "recover", None, "rolled back uncommitted writes: " + "; ".join(rolled))
            head = self._head()
        self._collect_frames()
        return head

    def _collect_frames(self) -> None:
        """Delete kept-frame files that no committed episode points at (left by killed adds or deletes)."""
        if not self.frames_dir.is_dir():
            return
        kept = {Path(p).name for p in self._episodes.search().select(["dataset_path"]).where(
            f"dataset_format = {sql_str(episode_files.NPZ)}").limit(None).to_arrow()["dataset_path"].to_pylist()}
        for f in self.frames_dir.iterdir():
            if f.name not in kept:
                f.unlink(missing_ok=True)

    def snapshot(self, seq: int | None = None) -> Snapshot:
        """The latest committed state (cached until the next commit), or the state right after history entry
        ``seq`` (time travel through LanceDB versions; entries older than a compaction's clean-up may be gone)."""
        if seq is not None:
            rows = self._history.search().where(f"seq = {int(seq)}").limit(1).to_arrow().to_pylist()
            if not rows:
                raise NotFound(f"history entry {seq} not found")
            h = rows[0]
            return Snapshot(seq=h["seq"], demos=self._db.open_table(DEMOS, version=h["demos_version"]),
                            episodes=self._db.open_table(EPISODES, version=h["episodes_version"]))
        head = self._head()
        with self._snap_lock:
            if self._snap is None or self._snap.seq != head["seq"]:
                self._snap = Snapshot(
                    seq=head["seq"], demos=self._db.open_table(DEMOS, version=head["demos_version"]),
                    episodes=self._db.open_table(EPISODES, version=head["episodes_version"]),
                )
            return self._snap

    def _maybe_compact(self) -> None:
        n = self.config.compact_every
        if n and self._demos.stats()["fragment_stats"]["num_fragments"] > n:
            self.compact()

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
        _validate_demos(episode, demos)
        thumbs = [thumbnails(d.images, self.config.thumb_max_side) for d in demos]
        with self._write_lock():
            head = self._recover()
            if self._episodes.count_rows(f"episode_id = {sql_str(episode.episode_id)}"):
                raise DuplicateEpisode(f"episode {episode.episode_id!r} is already in the library")
            seq = head["seq"] + 1
            fmt = episode_files.LEROBOT if dataset_path is not None else None
            if dataset_path is None and self.config.keep_frames:
                path = self.frames_dir / episode_files.frames_name(episode.episode_id)
                episode_files.save_npz(episode, path)
                dataset_path, fmt, episode_index = str(path.relative_to(self.data_dir)), episode_files.NPZ, None
            if demos:  # one add = one new version of the demos table, holding all of this episode's micro-demos
                self._demos.add(demo_rows(demos, thumbs, seq, self.config.vector_dim, dataset_path, episode_index))
            _pause_point("after_demos")
            self._episodes.add(episode_row(episode, len(demos), seq, dataset_path, fmt, episode_index))
            _pause_point("after_episode")
            self._commit(seq, "add", episode.episode_id, f"{len(demos)} micro-demos, {episode.length} frames")
        self._maybe_compact()
        return AddResult(episode.episode_id, len(demos), seq, dataset_path)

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
            row = self._episode_row(self._episodes, episode_id)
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
            _pause_point("after_relabel_demos")
            row["subtasks"] = spans_to_rows(spans)
            self._episodes.merge_insert("episode_id").when_matched_update_all().execute(
                pa.Table.from_pylist([row], schema=EPISODES_SCHEMA))
            self._commit(head["seq"] + 1, "relabel", episode_id, "; ".join(notes))
        return row

    def delete_episode(self, episode_id: str) -> int:
        """Delete an episode, its micro-demos and its kept frames. Returns the number of micro-demos deleted."""
        with self._write_lock():
            head = self._recover()
            row = self._episode_row(self._episodes, episode_id)
            where = f"episode_id = {sql_str(episode_id)}"
            n = self._demos.count_rows(where)
            self._demos.delete(where)
            _pause_point("after_delete_demos")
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
            known = set(self._select(self._demos, ["demo_id"], None)["demo_id"].to_pylist())
            missing = [d for d in demo_ids if d not in known]
            if missing:
                raise NotFound(f"unknown micro-demos: {missing[:5]}{' …' if len(missing) > 5 else ''}")
            data = pa.table({"demo_id": pa.array(demo_ids, pa.string()),
                             "vector": pa.FixedSizeListArray.from_arrays(pa.array(vectors.reshape(-1)),
                                                                         self.config.vector_dim)})
            self._demos.merge_insert("demo_id").when_matched_update_all().execute(data)
            self._commit(head["seq"] + 1, "set_vectors", None, note or f"{len(demo_ids)} vectors")
        return len(demo_ids)

    def compact(self) -> None:
        """Merge the small per-add files of all tables (old versions older than LanceDB's default 7 days go)."""
        with self._write_lock():
            head = self._recover()
            for table in (self._demos, self._episodes, self._history):
                table.optimize()
            self._commit(head["seq"] + 1, "compact", None, "compacted demos, episodes and history")

    # ---------------------------------------------------------------- reads (all from the committed snapshot)

    @staticmethod
    def _select(table, columns: list[str] | dict, where: str | None, row_id: bool = False) -> pa.Table:
        q = table.search().select(columns).limit(None)
        if row_id:
            q = q.with_row_id(True)
        if where:
            q = q.where(where)
        return q.to_arrow()

    @staticmethod
    def _page(table, where: str | None, sort_keys: list[str], columns: list[str] | dict, offset: int,
              limit: int) -> tuple[list[dict], int]:
        """Sort by ``sort_keys`` on a light scan of the matching rows, then fetch only the page's rows."""
        keys = Library._select(table, sort_keys, where, row_id=True)
        total = keys.num_rows
        if total == 0 or offset >= total:
            return [], total
        order = pc.sort_indices(keys, sort_keys=[(k, "ascending") for k in sort_keys])
        ids = keys["_rowid"].take(order[offset:offset + limit]).to_pylist()
        rows = table.take_row_ids(ids).select(columns).with_row_id().to_arrow()
        by_id = {r["_rowid"]: r for r in rows.to_pylist()}
        out = []
        for i in ids:
            r = by_id[i]
            r.pop("_rowid")
            out.append(r)
        return out, total

    @staticmethod
    def _episode_row(table, episode_id: str) -> dict:
        rows = Library._select(table, EPISODES_SCHEMA.names, f"episode_id = {sql_str(episode_id)}").to_pylist()
        if not rows:
            raise NotFound(f"episode {episode_id!r} not found")
        return rows[0]

    def list_demos(self, *, task: str | None = None, subtask: str | None = None, partition: str | None = None,
                   source: str | None = None, episode_id: str | None = None, offset: int = 0,
                   limit: int = 50) -> tuple[list[dict], int]:
        """One page of micro-demo summaries (no images, arrays or vectors) in add order, and the total count."""
        where = _Filters(task, subtask, partition, source, episode_id).where()
        columns = {c: c for c in SUMMARY_COLUMNS} | {"has_vector": "vector IS NOT NULL"}
        return self._page(self.snapshot().demos, where, ["added_seq", "subtask_index", "start", "demo_id"], columns,
                          offset, limit)

    def get_demo(self, demo_id: str, images: bool = False) -> dict:
        """One micro-demo as a dict: summary + proprio, actions (k, 14), waypoints (k, 2, 3) as arrays, thumbnails
        {camera: JPEG bytes} (+ full ``images`` if asked)."""
        cols = SUMMARY_COLUMNS + ["proprio", "actions", "waypoints", "thumbnails"] + (["images"] if images else [])
        columns = {c: c for c in cols} | {"has_vector": "vector IS NOT NULL"}
        rows = self._select(self.snapshot().demos, columns, f"demo_id = {sql_str(demo_id)}").to_pylist()
        if not rows:
            raise NotFound(f"micro-demo {demo_id!r} not found")
        r = rows[0]
        k = r["horizon"]
        r["proprio"] = np.asarray(r["proprio"], np.float32)
        r["actions"] = np.asarray(r["actions"], np.float32).reshape(k, 14)
        r["waypoints"] = np.asarray(r["waypoints"], np.float32).reshape(k, 2, 3)
        r["thumbnails"] = {im["camera"]: im["jpeg"] for im in r["thumbnails"] or []}
        if images:
            r["images"] = {im["camera"]: im["jpeg"] for im in r["images"] or []}
        return r

    def image(self, demo_id: str, camera: str, full: bool = False) -> bytes:
        """A micro-demo's thumbnail (or full image) of ``camera`` as JPEG bytes."""
        col = "images" if full else "thumbnails"
        rows = self._select(self.snapshot().demos, [col], f"demo_id = {sql_str(demo_id)}").to_pylist()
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
        where = _Filters(task, subtask, partition, source, episode_id).where()
        table = self._select(self.snapshot().demos, [c for c in demos_schema(1).names if c not in
                                                     ("vector", "thumbnails")], where)
        rows = table.to_pylist()
        rows.sort(key=lambda r: (r["added_seq"], r["subtask_index"], r["start"], r["demo_id"]))
        return [row_to_demo(r) for r in rows]

    def vectors(self, demo_ids: list[str] | None = None) -> dict[str, np.ndarray | None]:
        """demo_id → its vector (None where none was set)."""
        where = None if demo_ids is None else "demo_id IN (" + ", ".join(sql_str(d) for d in demo_ids) + ")"
        if demo_ids is not None and not demo_ids:
            return {}
        t = self._select(self.snapshot().demos, ["demo_id", "vector"], where)
        return {d: None if v is None else np.asarray(v, np.float32)
                for d, v in zip(t["demo_id"].to_pylist(), t["vector"].to_pylist())}

    def search(self, vector: np.ndarray, k: int = 5, *, task: str | None = None, subtask: str | None = None,
               partition: str | None = None, source: str | None = None,
               exclude_episode: str | None = None) -> list[dict]:
        """The ``k`` nearest micro-demos with a vector (L2), as summaries with ``_distance``."""
        f = _Filters(task, subtask, partition, source)
        if exclude_episode is not None:
            f.extra.append(f"episode_id != {sql_str(exclude_episode)}")
        q = self.snapshot().demos.search(np.asarray(vector, np.float32), vector_column_name="vector").select(
            SUMMARY_COLUMNS + ["_distance"]).limit(k)
        where = f.where()
        if where:
            q = q.where(where, prefilter=True)
        return q.to_arrow().to_pylist()

    def list_episodes(self, *, task: str | None = None, partition: str | None = None, source: str | None = None,
                      offset: int = 0, limit: int = 50) -> tuple[list[dict], int]:
        where = _Filters(task=task, partition=partition, source=source).where()
        return self._page(self.snapshot().episodes, where, ["added_seq", "episode_id"], EPISODE_SUMMARY_COLUMNS,
                          offset, limit)

    def get_episode(self, episode_id: str) -> dict:
        return self._episode_row(self.snapshot().episodes, episode_id)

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
        d = self._select(snap.demos, {"partition": "partition", "task": "task", "subtask_name": "subtask_name",
                                      "has_vector": "vector IS NOT NULL"}, None)
        e = self._select(snap.episodes, ["partition", "task"], None)

        def count(t: pa.Table, keys: list[str]) -> list[dict]:
            if t.num_rows == 0:
                return []
            g = t.group_by(keys).aggregate([([], "count_all")]).to_pylist()
            for r in g:
                r["count"] = r.pop("count_all")
            return sorted(g, key=lambda r: tuple(r[k] for k in keys))

        return {
            "n_demos": d.num_rows, "n_episodes": e.num_rows,
            "n_vectors": int(pc.sum(d["has_vector"]).as_py() or 0) if d.num_rows else 0,
            "demos_by_partition": count(d, ["partition"]), "demos_by_task": count(d, ["task"]),
            "demos_by_subtask": count(d, ["task", "subtask_name"]),
            "episodes_by_partition": count(e, ["partition"]), "episodes_by_task": count(e, ["task"]),
            "size_bytes": _du(self.root), "frames_bytes": _du(self.frames_dir), "version": snap.seq,
        }

    def history(self, limit: int | None = None) -> list[dict]:
        """The commit log, newest first: seq, at, op, episode_id, note, demos_version, episodes_version, counts."""
        rows = self._history.search().limit(None).to_arrow().to_pylist()
        rows.sort(key=lambda r: r["seq"], reverse=True)
        return rows[:limit] if limit is not None else rows

    def export_lerobot(self, out_dir: str | Path, *, episode_ids: list[str] | None = None,
                       partition: str | None = None, task: str | None = None,
                       overwrite: bool = False) -> tuple[Path, list[str]]:
        """Write the chosen episodes (default: all) as one LeRobot v3 dataset with ``lerobot_v3.write_dataset``."""
        from backend.library import lerobot_v3

        if episode_ids is None:
            rows, _ = self.list_episodes(partition=partition, task=task, limit=1 << 31)
            episode_ids = [r["episode_id"] for r in rows]
        if not episode_ids:
            raise NotFound("no episodes to export")
        for e in episode_ids:
            row = self.get_episode(e)  # fail before writing anything
            if not row["dataset_path"]:
                raise NotFound(f"episode {e!r}: its frames were not kept")
        out_dir = Path(out_dir)
        # a generator: one episode's frames in memory at a time; the writer renames the dataset into place at the end
        lerobot_v3.write_dataset((self.load_episode(e) for e in episode_ids), out_dir, overwrite=overwrite)
        return out_dir, episode_ids


def _du(path: Path) -> int:
    if not path.exists():
        return 0
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file())


__all__ = [
    "AddResult", "BuilderUnavailable", "DuplicateEpisode", "InvalidEpisode", "Library", "LibraryConfig", "LibraryError", "NotFound",
    "Snapshot", "default_data_dir", "default_to_microdemos", "validate_episode", "PARTITIONS", "SOURCES",
]

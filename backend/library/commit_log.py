"""The library's atomicity: a commit log over three LanceDB tables, a write lock, and recovery.

Three tables — ``demos``, ``episodes`` and ``history`` (``table_schema.py``). Every LanceDB write makes a new table
version; an operation writes ``demos`` (one ``add`` of all of an episode's micro-demos = one version), then
``episodes``, then appends one ``history`` row naming the two table versions it produced. That append is the commit
point. Readers open ``demos`` and ``episodes`` *at the versions of the last history row*, so they see a consistent
snapshot of both tables and never a write that was not committed (a process killed between the writes leaves
versions past the head that nobody reads). Writers hold an exclusive ``flock`` on ``<library>/.write.lock``
(released by the kernel when a process dies); before writing — and on open, when the lock is free — a writer rolls
any table whose latest version is past the head back to the head's version (``restore``), logs a ``recover`` entry,
and deletes kept-frame files no committed episode points at. The same scheme makes relabel and delete (two table
writes each) atomic.

Old versions cost disk: every compaction and every ``set_vectors`` rewrites the demos table, and until LanceDB's
clean-up (7 days) the superseded files stay. Measured: a 600-episode library built in one go (17 compactions, then
embedded) held 1,240 MB of tables, 113 MB once its old versions were deleted. ``compact`` therefore also deletes the
versions that stopped being their table's latest more than ``LibraryConfig.keep_versions_s`` ago, with the files only
they hold: a reader that opened a snapshot has that long to finish reading it (a later read re-opens the new head).
History entries whose versions are gone can no longer be opened with ``snapshot(seq)``.

Test hook: with ``ICIVLA_LIBRARY_PAUSE_AT=<point>`` a writer that reaches ``<point>`` (``after_demos``,
``after_episode``, ``after_relabel_demos``, ``after_delete_demos``) touches ``$ICIVLA_LIBRARY_PAUSE_FILE`` and sleeps,
so a test can SIGKILL it there.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import threading
import time
import warnings
from dataclasses import dataclass
from datetime import datetime, timedelta
from pathlib import Path
from typing import Iterator

import lancedb
import pyarrow as pa

from backend.library import episode_files
from backend.library.config import LibraryConfig, library_root
from backend.library.errors import LibraryError, NotFound
from backend.library.query import disk_usage
from backend.library.table_schema import (
    DEMOS, EPISODES, EPISODES_SCHEMA, HISTORY, HISTORY_SCHEMA, demos_schema, now_utc, sql_str,
)

PAUSE_ENV, PAUSE_FILE_ENV = "ICIVLA_LIBRARY_PAUSE_AT", "ICIVLA_LIBRARY_PAUSE_FILE"
# A read trusts its cached head while the history table's versions folder is unchanged and was last changed at least
# this long ago (file times are coarse: a commit within the same tick would not change them).
HEAD_SETTLE_NS = 50_000_000
# Slack between reading a table's versions and LanceDB's clean-up running (which measures age from its own clock):
# the oldest version to keep, and any made this long before it, survive.
PRUNE_MARGIN = timedelta(seconds=120)


@dataclass(frozen=True)
class Snapshot:
    """The committed state readers see: both tables pinned at the versions of history entry ``seq``."""

    seq: int
    demos: object  # LanceTable, read-only (checked out at a version)
    episodes: object


def pause_point(name: str) -> None:
    """The test hook: sleep here (forever) if ``$ICIVLA_LIBRARY_PAUSE_AT`` names this point."""
    if os.environ.get(PAUSE_ENV) == name:
        marker = os.environ.get(PAUSE_FILE_ENV)
        if marker:
            Path(marker).write_text(str(os.getpid()))
        while True:
            time.sleep(3600)


class CommitLog:
    """The tables of the library at ``root`` (created, or opened and recovered), the write lock and the commit log;
    ``Library`` builds its writes and reads on these.

    Args:
        config: where (``<data_dir>/library``: ``lance/`` tables, ``frames/`` kept frames) and the ``vector_dim`` and
            ``compact_every`` the tables follow; None: defaults (data dir from ``$ICIVLA_DATA_DIR`` or ./data).
    """

    def __init__(self, config: LibraryConfig | None = None):
        self.config = config or LibraryConfig()
        self.data_dir: Path = self.config.data_dir
        self.root = library_root(self.data_dir)
        self.frames_dir = self.root / "frames"
        self.root.mkdir(parents=True, exist_ok=True)
        self._db = lancedb.connect(str(self.root / "lance"), read_consistency_interval=timedelta(0))
        self._lock_path = self.root / ".write.lock"
        self._thread_lock = threading.RLock()
        self._lock_depth = 0
        self._lock_fd: int | None = None
        self._snap_lock = threading.Lock()
        self._snap: Snapshot | None = None
        self._snap_stamp: tuple | None = None  # the history versions folder's (mtime, inode) when _snap was read
        self._history_versions = self.root / "lance" / f"{HISTORY}.lance" / "_versions"
        if self._tables_exist():
            self._open_tables()
            with self._write_lock(blocking=False) as got:  # another process mid-write: leave its tables alone
                if got:
                    self._recover()
        else:
            with self._write_lock():
                self._create_tables()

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
        with self._snap_lock:
            self._snap_stamp = None  # the next read sees this commit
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
            try:
                return Snapshot(seq=h["seq"], demos=self._db.open_table(DEMOS, version=h["demos_version"]),
                                episodes=self._db.open_table(EPISODES, version=h["episodes_version"]))
            except ValueError as e:  # "Version N no longer exists": a compaction pruned it
                raise NotFound(f"history entry {seq}: its table versions were pruned by a compaction ({e})") from e
        stamp = self._history_stamp()
        with self._snap_lock:
            if stamp is not None and self._snap is not None and stamp == self._snap_stamp:
                return self._snap  # no commit since (by anyone): skip reading the head (~2 ms)
        head = self._head()
        with self._snap_lock:
            if self._snap is None or self._snap.seq != head["seq"]:
                self._snap = Snapshot(
                    seq=head["seq"], demos=self._db.open_table(DEMOS, version=head["demos_version"]),
                    episodes=self._db.open_table(EPISODES, version=head["episodes_version"]),
                )
            self._snap_stamp = stamp
            return self._snap

    def _history_stamp(self) -> tuple | None:
        """The history table's versions folder's (mtime, inode) if it has settled, else None (read the head)."""
        try:
            st = os.stat(self._history_versions)
        except OSError:
            return None
        if time.time_ns() - st.st_mtime_ns < HEAD_SETTLE_NS:
            return None
        return st.st_mtime_ns, st.st_ino

    def history(self, limit: int | None = None) -> list[dict]:
        """The commit log, newest first: seq, at, op, episode_id, note, demos_version, episodes_version, counts."""
        rows = self._history.search().limit(None).to_arrow().to_pylist()
        rows.sort(key=lambda r: r["seq"], reverse=True)
        return rows[:limit] if limit is not None else rows

    def history_between(self, after: int, upto: int) -> list[dict]:
        """History entries with ``after < seq <= upto``, oldest first (what a follower of the log applies)."""
        rows = self._history.search().where(f"seq > {int(after)} AND seq <= {int(upto)}").limit(None).to_arrow()
        return sorted(rows.to_pylist(), key=lambda r: r["seq"])

    def compact(self, keep_versions_s: float | None = None) -> dict:
        """Merge the small per-add files of all tables and delete the versions superseded more than
        ``keep_versions_s`` ago (None: the config's; 0: all but the latest — only when no other process reads the
        library). Returns the size of the tables on disk before and after [bytes]."""
        keep = self.config.keep_versions_s if keep_versions_s is None else keep_versions_s
        tables_dir = self.root / "lance"
        with self._write_lock():
            head = self._recover()
            before = disk_usage(tables_dir)
            for table in (self._demos, self._episodes, self._history):
                with warnings.catch_warnings():  # keep=0 is the caller's promise that nobody else reads
                    warnings.filterwarnings("ignore", message=r"optimize\(cleanup_older_than=0\)")
                    table.optimize(cleanup_older_than=prune_age(table.list_versions(), keep, datetime.now()))
            self._commit(head["seq"] + 1, "compact", None, "compacted demos, episodes and history"
                         + (f"; pruned versions superseded over {keep:g} s ago" if keep is not None else ""))
            return {"bytes_before": before, "bytes_after": disk_usage(tables_dir), "keep_versions_s": keep}

    def _maybe_compact(self) -> None:
        n = self.config.compact_every
        if n and self._demos.stats()["fragment_stats"]["num_fragments"] > n:
            self.compact()


def prune_age(versions: list[dict], keep_s: float | None, now: datetime) -> timedelta | None:
    """LanceDB's ``cleanup_older_than`` that deletes only the versions superseded more than ``keep_s`` before
    ``now`` — a version is superseded when the next one is made, the latest by the compaction about to run.

    ``versions``: ``table.list_versions()`` (``version``, ``timestamp``, naive local time like ``now``). None keeps
    LanceDB's default (7 days); 0 deletes every version but the latest.
    """
    if keep_s is None:
        return None
    if keep_s <= 0:
        return timedelta(0)
    vs = sorted(versions, key=lambda v: v["version"])
    cutoff = now - timedelta(seconds=keep_s)
    oldest_kept = next((v for v, nxt in zip(vs, vs[1:]) if nxt["timestamp"] > cutoff), vs[-1])
    return max(now - oldest_kept["timestamp"], timedelta(0)) + PRUNE_MARGIN


__all__ = ["CommitLog", "PAUSE_ENV", "PAUSE_FILE_ENV", "Snapshot", "pause_point", "prune_age"]

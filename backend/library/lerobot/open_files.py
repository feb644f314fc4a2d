"""Files kept open between reads: a small per-process LRU, shared by the dataset's readers (PyAV containers of the
videos, ``pyarrow`` readers of the data files with their row-group maps).

Opening is the expensive part of a read: PyAV parses a partition video's whole index (40-80 ms for 354k frames),
a data file's footer names the row groups of each episode. So each reader keeps what it opened, keyed by the file's
state — (path, inode, mtime, size) — and opens afresh a file that was replaced (another inode: an atomic rename),
rewritten or appended to since; the older state of the same path is dropped at once. One thread at a time uses an
entry (its lock); an entry evicted while in use closes when its last user lets go. A forked child starts empty: a
handle shared with the parent would share its file offset.
"""

from __future__ import annotations

import os
import threading
import weakref
from collections import OrderedDict
from contextlib import contextmanager
from pathlib import Path
from typing import Callable, Generic, Iterator, TypeVar

T = TypeVar("T")

_ALL: "weakref.WeakSet[OpenFiles]" = weakref.WeakSet()


class OpenFiles(Generic[T]):
    """``with files.use(path) as handle:`` — ``opener(path)`` once per file state, then the kept handle."""

    def __init__(self, opener: Callable[[str], T], max_open: int = 8):
        if max_open < 1:
            raise ValueError(f"max_open must be >= 1, got {max_open}")
        self._opener = opener
        self.max_open = max_open
        self._entries: OrderedDict[tuple, tuple[T, threading.Lock]] = OrderedDict()
        self._lock = threading.Lock()
        _ALL.add(self)

    @staticmethod
    def state(path: str | Path) -> tuple:
        st = os.stat(path)
        return str(path), st.st_ino, st.st_mtime_ns, st.st_size

    @contextmanager
    def use(self, path: str | Path) -> Iterator[T]:
        key = self.state(path)
        with self._lock:
            entry = self._entries.pop(key, None)
            if entry is None:
                for k in [k for k in self._entries if k[0] == key[0]]:  # an older state of the same file
                    del self._entries[k]
                entry = (self._opener(key[0]), threading.Lock())
            self._entries[key] = entry  # most recently used last
            while len(self._entries) > self.max_open:
                self._entries.popitem(last=False)
        handle, lock = entry
        with lock:
            yield handle

    def states(self, path: str | Path) -> list[tuple]:
        """The kept states of ``path`` (at most one)."""
        with self._lock:
            return [k for k in self._entries if k[0] == str(path)]

    def __len__(self) -> int:
        return len(self._entries)

    def clear(self) -> None:
        with self._lock:
            self._entries.clear()

    def _forget_after_fork(self) -> None:  # the child's lock may have been held by a parent thread: a new one
        self._lock = threading.Lock()
        self._entries = OrderedDict()


def _after_fork_in_child() -> None:
    for files in list(_ALL):
        files._forget_after_fork()


os.register_at_fork(after_in_child=_after_fork_in_child)

"""LibraryProvider: a ``Library`` opened on first use, shared by whoever holds the provider (the API, the teleop
session, the UI's Library panel), so a process that never touches the library creates nothing on disk.

    get_library = LibraryProvider(data_dir="data")
    get_library().counts()              # opens <data_dir>/library the first time
"""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Callable


class LibraryProvider:
    """Args:
    library: an open ``Library`` to serve, a callable returning one (called once, on first use), or None: open
        ``Library(LibraryConfig(data_dir=data_dir))`` on first use.
    data_dir: the library's data dir when ``library`` is None (None: ``$ICIVLA_DATA_DIR`` or ./data).
    """

    def __init__(self, library=None, data_dir: str | Path | None = None):
        self._source: Callable | None = library if callable(library) else None
        self._library = None if callable(library) else library
        self._data_dir = data_dir
        self._lock = threading.Lock()

    def __call__(self):
        with self._lock:
            if self._library is None:
                if self._source is not None:
                    self._library = self._source()
                else:
                    from backend.library.config import LibraryConfig
                    from backend.library.store import Library

                    self._library = Library(LibraryConfig(data_dir=self._data_dir))
            return self._library


__all__ = ["LibraryProvider"]

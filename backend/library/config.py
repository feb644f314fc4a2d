"""Where generated data and the library live, and how the library stores micro-demos: ``LibraryConfig``.

The data directory (``$ICIVLA_DATA_DIR`` or ``./data``) and the names inside it are spelled here once::

    <data dir>/library/                 the LanceDB tables, kept frames, and the statistics micro-demos are cut with
    <data dir>/library/norm_stats.json  action/proprio min–max bounds (``models.normalization.NormStats``)
    <data dir>/library/workspace.json   the grippers' workspace box (``models.normalization.WorkspaceBounds``)
    <data dir>/episodes/<config>/       generated partitions (``icivla data generate``)
    <data dir>/exports/<name>/          LeRobot v3 exports of the library
    <data dir>/recordings/              rerun ``.rrd`` files of expert runs and teleop sessions
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from backend.library.images import THUMB_MAX_SIDE


DATA_DIR_ENV = "ICIVLA_DATA_DIR"
LIBRARY_DIR, EPISODES_DIR, EXPORTS_DIR, RECORDINGS_DIR = "library", "episodes", "exports", "recordings"
NORM_STATS_FILE, WORKSPACE_FILE = "norm_stats.json", "workspace.json"


def default_data_dir() -> Path:
    """``$ICIVLA_DATA_DIR`` or ``./data``."""
    return Path(os.environ.get(DATA_DIR_ENV) or "data")


def library_root(data_dir: str | Path | None = None) -> Path:
    """``<data_dir>/library`` (None: the default data dir)."""
    return Path(data_dir if data_dir is not None else default_data_dir()) / LIBRARY_DIR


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
    keep_versions_s: [s] a compaction deletes the table versions superseded longer ago than this (with the files only
        they hold); a reader has that long to finish with a snapshot it opened. None: LanceDB's default, 7 days.
    """

    data_dir: str | Path | None = None
    vector_dim: int = 256
    thumb_max_side: int = THUMB_MAX_SIDE
    keep_frames: bool = True
    compact_every: int = 32  # ~0.5 s for 6k micro-demos; a listing over 57 fragments took ~3x one over 1
    keep_versions_s: float | None = 600.0

    def __post_init__(self):
        self.data_dir = Path(self.data_dir) if self.data_dir is not None else default_data_dir()
        if not 1 <= self.vector_dim <= 65536:
            raise ValueError(f"vector_dim must be in 1..65536, got {self.vector_dim}")
        if self.thumb_max_side < 8:
            raise ValueError(f"thumb_max_side must be >= 8 px, got {self.thumb_max_side}")
        if self.compact_every < 0:
            raise ValueError(f"compact_every must be >= 0, got {self.compact_every}")
        if self.keep_versions_s is not None and not self.keep_versions_s >= 0:
            raise ValueError(f"keep_versions_s must be >= 0 or None, got {self.keep_versions_s}")


__all__ = [
    "DATA_DIR_ENV", "EPISODES_DIR", "EXPORTS_DIR", "LIBRARY_DIR", "LibraryConfig", "NORM_STATS_FILE", "RECORDINGS_DIR",
    "WORKSPACE_FILE", "default_data_dir", "library_root",
]

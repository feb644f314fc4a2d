"""The demonstration library (Stage I of the paper): episodes → LeRobot v3 files → segmentation → micro-demos →
LanceDB table.

    from backend.library import Library, LibraryConfig, NotFound
    lib = Library(LibraryConfig(data_dir="data"))        # <data_dir>/library/{lance,frames}
    lib.add_episode(episode)                            # all of its micro-demos appear, or none

Modules, one concept each: ``schema`` (EpisodeData, SubtaskSpan, MicroDemo), ``partitions`` (names and seed ranges),
``config`` (data dir, file names, LibraryConfig), ``store`` (Library), ``commit_log`` (atomicity), ``validation``,
``query``, ``table_schema``, ``errors``, ``provider`` (open on first use), ``microdemo`` and ``default_builder``
(episode → micro-demos), ``segmenter`` (teleop episodes → subtask spans), ``build`` (fit statistics, fill the
library), ``generate`` (expert episodes into partitions), ``episode_files`` (kept frames), ``thumbnails``,
``atomic_dir``, and the ``lerobot`` package (LeRobot v3 datasets).

The names below load their modules on first use, so ``import backend.library.schema`` does not load LanceDB.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "Library": "store", "AddResult": "store",
    "LibraryConfig": "config", "default_data_dir": "config", "library_root": "config",
    "NORM_STATS_FILE": "config", "WORKSPACE_FILE": "config",
    "LibraryProvider": "provider",
    "BuilderUnavailable": "errors", "DuplicateEpisode": "errors", "InvalidEpisode": "errors",
    "LibraryError": "errors", "NotFound": "errors",
    "EpisodeData": "schema", "MicroDemo": "schema", "SubtaskSpan": "schema", "SOURCES": "schema",
    "PARTITIONS": "partitions",
    "default_to_microdemos": "default_builder",
}


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module 'backend.library' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))


__all__ = sorted(_EXPORTS)

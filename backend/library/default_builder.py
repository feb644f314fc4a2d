"""The default micro-demo builder: ``MicroDemoBuilder`` fed with the training split's statistics, read from the
library directory (written by ``backend.library.build.install_stats``)."""

from __future__ import annotations

from pathlib import Path
from typing import Callable

from backend.library.config import NORM_STATS_FILE, WORKSPACE_FILE, library_root
from backend.library.errors import BuilderUnavailable
from backend.library.schema import EpisodeData, MicroDemo


def default_builder(data_dir: str | Path):
    """The ``MicroDemoBuilder`` the library cuts with: the training split's action statistics and workspace bounds,
    read from ``<data_dir>/library/norm_stats.json`` (``models.normalization.NormStats``) and ``.../workspace.json``
    (``models.normalization.WorkspaceBounds``), with the default ``MicroDemoConfig``."""
    from backend.library.microdemo import MicroDemoBuilder, MicroDemoConfig
    from models.normalization import NormStats, WorkspaceBounds

    root = library_root(data_dir)
    missing = [str(root / f) for f in (NORM_STATS_FILE, WORKSPACE_FILE) if not (root / f).is_file()]
    if missing:
        raise BuilderUnavailable(f"cannot cut micro-demos: missing {', '.join(missing)} (fit them on the "
                                 "training split first)")
    return MicroDemoBuilder(MicroDemoConfig(), NormStats.load(root / NORM_STATS_FILE),
                            WorkspaceBounds.load(root / WORKSPACE_FILE))


def default_to_microdemos(data_dir: str | Path) -> Callable[[EpisodeData], list[MicroDemo]]:
    """``default_builder(data_dir).from_episode``."""
    return default_builder(data_dir).from_episode


__all__ = ["default_builder", "default_to_microdemos"]

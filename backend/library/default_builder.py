"""The default micro-demo builder: ``MicroDemoBuilder`` fed with the training split's statistics, read from the
library directory (written by ``backend.library.build.install_stats``)."""

from __future__ import annotations

from pathlib import Path
from typing import Callable

from backend.library.errors import BuilderUnavailable
from backend.library.schema import EpisodeData, MicroDemo

NORM_STATS_FILE, WORKSPACE_FILE = "norm_stats.json", "workspace.json"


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


__all__ = ["NORM_STATS_FILE", "WORKSPACE_FILE", "default_to_microdemos"]

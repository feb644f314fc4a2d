"""What ``icivla serve`` does before it starts when the data dir has no library: build the default one
(``backend.library.first_start``), embedded by the retriever the workbench is about to serve, so the Retrieval panel
can rank its items at once. ``icivla library default`` runs the same ahead of time.

    summary = first_start("data", resolve())     # None: the library already holds episodes
"""

from __future__ import annotations

from pathlib import Path

from app.checkpoints import ServeCheckpoints
from backend.library.first_start import DefaultLibraryConfig, ensure_default_library, needs_default_library, report


def first_start(data_dir: str | Path, checkpoints: ServeCheckpoints | None = None,
                config: DefaultLibraryConfig | None = None, progress: bool = True) -> dict | None:
    """Build the default library if ``<data dir>/library`` holds no episode; returns its summary (None: nothing to
    do). Its micro-demos get vectors from ``checkpoints.retriever`` (else the newest retriever of the data dir, if
    any); a retriever that does not load only means no vectors yet (the Retrieval panel says why)."""
    if not needs_default_library(data_dir):
        return None
    embedder, path = _embedder(Path(data_dir), checkpoints or ServeCheckpoints())
    summary = ensure_default_library(data_dir, config, embedder=embedder.embed_demos if embedder else None,
                                     progress=progress)
    if summary is not None:
        summary["embedded_with"] = path
    return summary


def _embedder(data_dir: Path, checkpoints: ServeCheckpoints):
    """(the retriever to embed the new micro-demos with, its checkpoint) or (None, None)."""
    if checkpoints.embedder is not None:  # the shipped one, loaded by its check already
        return checkpoints.embedder, checkpoints.retriever
    from backend.runtime.retrieval import default_checkpoint

    path = checkpoints.retriever or default_checkpoint(data_dir)
    if path is None:
        report("no retriever checkpoint: the default library's micro-demos get no vectors yet "
               "(`icivla retriever index` adds them)")
        return None, None
    from backend.library.config import LibraryConfig
    from models.retriever.checkpoint import load_checkpoint
    from models.retriever.errors import RetrieverError

    try:
        return load_checkpoint(path, expect_dim=LibraryConfig(data_dir=data_dir).vector_dim), str(path)
    except (RetrieverError, OSError) as e:
        report(f"retriever {path} does not load ({e}); the default library's micro-demos get no vectors yet")
        return None, None


__all__ = ["first_start"]

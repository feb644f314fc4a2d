"""Build a directory out of sight and rename it into place when complete, so an interrupted write never leaves a
half-written directory at its destination: a hidden sibling ``.<name>.partial-<pid>-<random>`` per writer."""

from __future__ import annotations

import os
import shutil
import uuid
from pathlib import Path


def partial_dir(dst: Path) -> Path:
    """A hidden sibling of ``dst`` to build it in: ``.<name>.partial-<pid>-<random>``."""
    return dst.parent / f".{dst.name}.partial-{os.getpid()}-{uuid.uuid4().hex[:8]}"


def remove_stale_partials(dst: Path) -> None:
    """Remove what killed writers of ``dst`` left behind (partial dirs whose process no longer runs)."""
    if not dst.parent.is_dir():
        return
    for p in dst.parent.glob(f".{dst.name}.partial-*"):
        try:
            pid = int(p.name.rsplit(".partial-", 1)[1].split("-")[0])
            os.kill(pid, 0)
        except ProcessLookupError:
            shutil.rmtree(p, ignore_errors=True)
        except (ValueError, IndexError, PermissionError):
            continue


def move_into_place(src: Path, dst: Path, overwrite: bool) -> None:
    """Rename a finished directory to ``dst``; an existing ``dst`` (overwrite) is moved aside first, then removed."""
    old = None
    if dst.exists():
        if not overwrite:
            raise FileExistsError(f"{dst} exists; pass overwrite=True to replace it")
        old = dst.parent / f".{dst.name}.old-{os.getpid()}-{uuid.uuid4().hex[:8]}"
        dst.rename(old)
    src.rename(dst)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


__all__ = ["move_into_place", "partial_dir", "remove_stale_partials"]

"""The retrieval pool of a rollout: the library partition's micro-demos as a ``WindowCache`` at a policy's image
sizes, built once and kept under ``<data dir>/cache/policy/`` (the same key ``icivla policy train`` uses, so a
trained policy's pool is found again)."""

from __future__ import annotations

from pathlib import Path


def library_pool(data_dir: str | Path, cfg, progress: bool = False):
    """(WindowCache of the library partition's micro-demos at ``cfg``'s cameras and sizes, library snapshot
    version). Raises FileNotFoundError when the library holds none."""
    from backend.library import Library, LibraryConfig
    from backend.library.partitions import LIBRARY
    from models.normalization import NormStats
    from backend.library import NORM_STATS_FILE
    from models.policy.data import WindowCache, cache_key, cached

    data_dir = Path(data_dir)
    lib = Library(LibraryConfig(data_dir=data_dir))
    n_demos, _ = lib.counts()
    if not n_demos:
        raise FileNotFoundError(f"the library in {lib.root} holds no micro-demos: run `icivla library build "
                                "--episodes <generated dir>` first")
    version = lib.snapshot().seq
    sizes = {c: cfg.image_sizes[c] for c in cfg.cameras}
    meta = {"norm_stats": NormStats.load(lib.root / NORM_STATS_FILE).to_json(), "source": "library"}

    def make():
        demos = lib.demos(partition=LIBRARY)
        if not demos:
            raise FileNotFoundError(f"the library in {lib.root} holds no micro-demos of the library partition")
        return WindowCache.from_demos(demos, cfg, meta)

    return cached(data_dir / "cache" / "policy" / f"library-{cache_key(str(lib.root), version, sizes)}", make)


__all__ = ["library_pool"]

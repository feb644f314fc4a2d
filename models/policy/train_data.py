"""Where a policy training run's windows come from: ``load_caches`` turns the CLI's arguments into the train, pool
and validation ``WindowCache``s and the action statistics, from saved caches or from the library plus a generated
dir (each cached once under ``<data dir>/cache/policy``, keyed by what it was built from).

    train_c, pool_c, val_c, stats, data_meta = load_caches(args, cfg, data_dir, need_pool=True)
"""

from __future__ import annotations

from pathlib import Path

from models.normalization import NormStats
from models.policy.configuration_policy import PolicyConfig
from models.policy.data import WindowCache


def load_caches(args, cfg: PolicyConfig, data_dir: Path, need_pool: bool = True):
    """(train, pool, val, stats, data_meta) from saved caches or from the library + a generated dir. ``need_pool``
    False (a variant without context, or one whose contexts come from the training windows): the library's windows
    are not cached, and pool is None, so a data dir whose library holds no micro-demos will do."""
    from models.policy.cache_build import episodes_cache
    from models.policy.data import cache_key, cached

    if args.train_cache:
        train_c = WindowCache.load(args.train_cache)
        pool_c = WindowCache.load(args.pool_cache) if args.pool_cache else None
        val_c = WindowCache.load(args.val_cache) if args.val_cache else None
        stats = NormStats.from_json(train_c.meta["norm_stats"])
        return train_c, pool_c, val_c, stats, {"train_cache": args.train_cache, "pool_cache": args.pool_cache,
                                               "val_cache": args.val_cache}
    from backend.library import NORM_STATS_FILE, Library, LibraryConfig

    if not args.episodes:
        raise ValueError("give --episodes (a generated dir) or --train-cache")
    lib = Library(LibraryConfig(data_dir=data_dir))
    stats = NormStats.load(lib.root / NORM_STATS_FILE)
    sizes = {c: cfg.image_sizes[c] for c in cfg.cameras}
    meta = {"norm_stats": stats.to_json()}
    root = data_dir / "cache" / "policy"
    version = lib.snapshot().seq
    pool_c = cached(root / f"library-{cache_key(str(lib.root), version, sizes)}",
                    lambda: WindowCache.from_demos(lib.demos(partition="library"), cfg, meta | {"source": "library"})) \
        if need_pool else None
    out = {}
    stride = getattr(args, "window_stride", None)
    for part in ("policy_train", "validation"):
        s = stride if part == "policy_train" else None  # validation keeps the library's windows
        key = cache_key(str(Path(args.episodes).resolve()), part, sizes, stats.to_json(), "last_action+goal",
                        *([s] if s else []))
        dest = root / f"{part}-{key}"
        out[part] = cached(dest, lambda part=part, s=s, dest=dest: episodes_cache(
            args.episodes, part, data_dir, cfg, meta | {"source": f"{args.episodes}:{part}", "window_stride": s},
            s, workers=getattr(args, "cache_workers", 1) or 1, progress=not getattr(args, "json", False),
            out=dest))  # joined on disk: a 4,200-episode cache (~13 GB) never sits in memory
    return out["policy_train"], pool_c, out["validation"], stats, {
        "episodes": str(args.episodes), "library": str(lib.root), "library_version": version,
        **({"window_stride": stride} if stride else {})}


__all__ = ["load_caches"]

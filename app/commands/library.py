"""`icivla library build`, `icivla library default`, `icivla library stats` and `icivla library compact`."""

from __future__ import annotations

import sys


def register(groups) -> None:
    p = groups.add_parser("library", help="the micro-demonstration library (LanceDB)")
    verbs = p.add_subparsers(dest="verb", required=True)

    b = verbs.add_parser("build", help="fit training-split statistics and add the library partition's episodes "
                                       "(a generated dir without a library partition: the statistics only, for "
                                       "training)")
    b.add_argument("--episodes", required=True, help="a generated dir (`icivla data generate` output)")
    b.add_argument("--data-dir", help="library data dir (default: $ICIVLA_DATA_DIR or ./data)")
    b.add_argument("--refit", action="store_true", help="replace existing statistics (only for an empty library)")
    b.add_argument("--retriever", metavar="DIR",
                   help="embed the added micro-demos with this retriever checkpoint as they go in (default: none; "
                        "`icivla retriever index --only-missing` adds vectors later)")
    b.add_argument("--json", action="store_true")
    b.set_defaults(func=cmd_build)

    d = verbs.add_parser("default", help="what `icivla serve` does on its first start: record a few expert "
                                         "episodes of every task family and build the library from them (only if "
                                         "the data dir has no library; resumable)")
    d.add_argument("--data-dir", help="library data dir (default: $ICIVLA_DATA_DIR or ./data)")
    d.add_argument("--episodes-per-task", type=int, default=8, help="library-partition episodes per task family")
    d.add_argument("--tasks", nargs="*", help="only these task families (default: all)")
    d.add_argument("--workers", type=int, default=1, help="generation processes")
    d.add_argument("--retriever", metavar="DIR",
                   help="embed the micro-demos with this retriever (default: the one `icivla serve` would load: "
                        "checkpoints/retriever if shipped, else the newest <data dir>/retriever/full/cycle_N)")
    d.add_argument("--no-shipped-checkpoints", action="store_true", help="ignore checkpoints/retriever")
    d.add_argument("--json", action="store_true")
    d.set_defaults(func=cmd_default)

    s = verbs.add_parser("stats", help="counts by partition, task, subtask; size on disk")
    s.add_argument("--data-dir")
    s.add_argument("--json", action="store_true")
    s.set_defaults(func=cmd_stats)

    c = verbs.add_parser("compact", help="merge the tables' small files and delete old table versions (the disk "
                                         "a library's past writes still hold)")
    c.add_argument("--data-dir")
    c.add_argument("--keep-versions-s", type=float, default=None, metavar="S",
                   help="keep the versions superseded within the last S seconds, so a reader (a running `icivla "
                        "serve`) can finish a snapshot it opened (default: the library config's, 600); 0 keeps "
                        "only the latest: use it when nothing else reads this library")
    c.add_argument("--json", action="store_true")
    c.set_defaults(func=cmd_compact)


def _open(data_dir):
    from backend.library import Library, LibraryConfig

    return Library(LibraryConfig(data_dir=data_dir))


def cmd_build(args) -> int:
    from pathlib import Path

    from tqdm import tqdm

    from app.commands.output import emit
    from backend.library.build import build_library, fit_training_stats, install_stats
    from backend.library.config import NORM_STATS_FILE, WORKSPACE_FILE, library_root
    from backend.library.partitions import LIBRARY

    lib = _open(args.data_dir)
    n_demos, _ = lib.counts()
    root = library_root(lib.data_dir)
    has_stats = (root / NORM_STATS_FILE).is_file() and (root / WORKSPACE_FILE).is_file()
    has_library = (Path(args.episodes) / LIBRARY / "meta" / "info.json").is_file()  # not in a training-only run
    if args.retriever:
        from models.retriever.checkpoint import load_checkpoint
        from models.retriever.errors import RetrieverError

        try:
            enc = load_checkpoint(args.retriever, expect_dim=lib.config.vector_dim)
        except (RetrieverError, OSError) as e:
            print(f"error: retriever {args.retriever} does not load: {e}", file=sys.stderr)
            return 2
        lib.set_embedder(enc.embed_demos)
    fitted = False  # an existing library keeps the statistics its micro-demos were cut with
    try:
        if args.refit and n_demos:
            raise ValueError(f"the library holds {n_demos} micro-demos normalised with the current statistics")
        if args.refit or not has_stats or not has_library:
            # a library-only generation (more episodes for a library that has its statistics) needs no policy_train
            stats, bounds = fit_training_stats(args.episodes)
            try:
                install_stats(lib.data_dir, stats, bounds, overwrite=args.refit)
                fitted = True
            except FileExistsError:
                pass
    except (FileNotFoundError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if has_library:
        bar = tqdm(desc="library build", unit="ep", disable=args.json)

        def progress(i, n):
            bar.total = n
            bar.update(1)

        res = build_library(lib, args.episodes, progress=progress)
        bar.close()
    else:
        res = {"episodes_added": 0, "micro_demos_added": 0, "episodes_in_partition": 0}
    res = {**res, "library_partition": has_library, "stats_fitted": fitted, "library": str(lib.root),
           "embedded_with": args.retriever if has_library else None,
           "counts": dict(zip(("micro_demos", "episodes"), lib.counts()))}
    if has_library:
        text = (f"added {res['episodes_added']} episodes ({res['micro_demos_added']} micro-demos) to "
                f"{res['library']}; now {res['counts']['micro_demos']} micro-demos"
                + ("" if fitted else " (kept existing statistics)"))
    else:
        text = (f"{args.episodes} has no {LIBRARY} partition: no episodes added; statistics "
                + ("fitted from its policy_train" if fitted else "kept (the library has its own)"))
    emit(res, args.json, text)
    return 0


def cmd_default(args) -> int:
    from app.checkpoints import ShippedCheckpointError, resolve
    from app.commands.output import emit
    from app.first_start import first_start
    from backend.library import default_data_dir
    from backend.library.first_start import DefaultLibraryConfig, DefaultLibraryError, library_counts

    data_dir = args.data_dir or default_data_dir()
    try:
        config = DefaultLibraryConfig(episodes_per_task=args.episodes_per_task, tasks=tuple(args.tasks or ()),
                                      workers=args.workers)
        config.generate_config().task_list()  # unknown task names fail here, before anything is recorded
        picked = resolve(retriever=args.retriever, use_shipped=not args.no_shipped_checkpoints)
        res = first_start(data_dir, picked, config, progress=not args.json)
    except (ValueError, ShippedCheckpointError, DefaultLibraryError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted: what was recorded and built is kept; run the same command again to resume",
              file=sys.stderr)
        return 130
    if res is None:
        n_demos, n_episodes = library_counts(data_dir)
        res = {"built": False, "micro_demos": n_demos, "episodes": n_episodes}
        emit(res, args.json, f"the library in {data_dir} already holds {n_episodes} episodes ({n_demos} "
                             "micro-demos): nothing to do")
        return 0
    res["built"] = True
    emit(res, args.json, f"built {res['library']}: {res['episodes']} episodes, {res['micro_demos']} micro-demos "
                         f"in {res['seconds']['total']:.0f} s (episodes kept in {res['episodes_dir']})")
    return 0


def cmd_stats(args) -> int:
    from app.commands.output import emit

    st = _open(args.data_dir).stats()
    lines = [f"{k}: {v}" for k, v in st.items() if not isinstance(v, dict)]
    for k, v in st.items():
        if isinstance(v, dict):
            lines.append(f"{k}:")
            lines += [f"  {kk}: {vv}" for kk, vv in v.items()]
    emit(st, args.json, "\n".join(lines))
    return 0


def cmd_compact(args) -> int:
    from app.commands.output import emit

    if args.keep_versions_s is not None and not args.keep_versions_s >= 0:
        print(f"error: --keep-versions-s must be >= 0, got {args.keep_versions_s}", file=sys.stderr)
        return 2
    res = _open(args.data_dir).compact(keep_versions_s=args.keep_versions_s)
    mb = 1 << 20
    emit(res, args.json, f"compacted: tables {res['bytes_before'] / mb:.1f} MB -> {res['bytes_after'] / mb:.1f} MB "
                         f"(versions superseded within {res['keep_versions_s']:g} s kept)")
    return 0

"""`icivla library build` and `icivla library stats`."""

from __future__ import annotations

import sys


def register(groups) -> None:
    p = groups.add_parser("library", help="the micro-demonstration library (LanceDB)")
    verbs = p.add_subparsers(dest="verb", required=True)

    b = verbs.add_parser("build", help="fit training-split statistics and add the library partition's episodes")
    b.add_argument("--episodes", required=True, help="a generated dir (`icivla data generate` output)")
    b.add_argument("--data-dir", help="library data dir (default: $ICIVLA_DATA_DIR or ./data)")
    b.add_argument("--refit", action="store_true", help="replace existing statistics (only for an empty library)")
    b.add_argument("--json", action="store_true")
    b.set_defaults(func=cmd_build)

    s = verbs.add_parser("stats", help="counts by partition, task, subtask; size on disk")
    s.add_argument("--data-dir")
    s.add_argument("--json", action="store_true")
    s.set_defaults(func=cmd_stats)


def _open(data_dir):
    from backend.library import Library, LibraryConfig

    return Library(LibraryConfig(data_dir=data_dir))


def cmd_build(args) -> int:
    from tqdm import tqdm

    from app.commands.output import emit
    from backend.library.build import build_library, fit_training_stats, install_stats

    lib = _open(args.data_dir)
    n_demos, _ = lib.counts()
    try:
        stats, bounds = fit_training_stats(args.episodes)
        if args.refit and n_demos:
            raise ValueError(f"the library holds {n_demos} micro-demos normalised with the current statistics")
        try:
            install_stats(lib.data_dir, stats, bounds, overwrite=args.refit)
            fitted = True
        except FileExistsError:
            fitted = False  # keep the statistics the library's micro-demos were cut with
    except (FileNotFoundError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    bar = tqdm(desc="library build", unit="ep", disable=args.json)

    def progress(i, n):
        bar.total = n
        bar.update(1)

    res = build_library(lib, args.episodes, progress=progress)
    bar.close()
    res = {**res, "stats_fitted": fitted, "library": str(lib.root), "counts": dict(zip(("micro_demos", "episodes"),
                                                                                        lib.counts()))}
    emit(res, args.json, f"added {res['episodes_added']} episodes ({res['micro_demos_added']} micro-demos) to "
                         f"{res['library']}; now {res['counts']['micro_demos']} micro-demos"
                         + ("" if fitted else " (kept existing statistics)"))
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

"""`icivla data generate` and `icivla data export`."""

from __future__ import annotations

import sys

from backend.library.partitions import LIBRARY, PARTITIONS
from backend.library.schema import SOURCES


def register(groups) -> None:
    p = groups.add_parser("data", help="record expert episodes into partitions; export LeRobot v3 datasets")
    verbs = p.add_subparsers(dest="verb", required=True)

    g = verbs.add_parser("generate", help="record scripted-expert episodes for every task into the five partitions")
    g.add_argument("--config", default="tiny", choices=["tiny", "bench", "full"],
                   help="tiny: 2 short tasks x 1 episode per partition; bench: every task x 2 (throughput run); "
                        "full: every task x 300")
    g.add_argument("--out", help="output directory (default: $ICIVLA_DATA_DIR or ./data, then episodes/<config>)")
    g.add_argument("--workers", type=int, default=2)
    g.add_argument("--tasks", nargs="*", help="only these tasks (default: the config's)")
    g.add_argument("--overwrite", action="store_true", help="replace an existing output directory when done")
    g.add_argument("--result", help="also write the throughput/size figures to this results JSON (with provenance)")
    g.add_argument("--json", action="store_true")
    g.set_defaults(func=cmd_generate)

    e = verbs.add_parser("export", help="write episodes as a LeRobot v3 dataset: the library's (default, teleoperated "
                                        "ones included) or a generated dataset's")
    e.add_argument("--src", help="a LeRobot v3 dataset dir, or a generated dir with manifest.json "
                                 "(default: the library in --data-dir)")
    e.add_argument("--data-dir", help="library data dir (default: $ICIVLA_DATA_DIR or ./data)")
    e.add_argument("--task", help="library export: only this task")
    e.add_argument("--source", choices=SOURCES, help="library export: only this source")
    e.add_argument("--partition", default=LIBRARY, choices=PARTITIONS,
                   help="which partition of a generated dir (default: library)")
    e.add_argument("--out", required=True)
    e.add_argument("--overwrite", action="store_true")
    e.add_argument("--json", action="store_true")
    e.set_defaults(func=cmd_export)


def cmd_generate(args) -> int:
    from dataclasses import replace
    from pathlib import Path

    from tqdm import tqdm

    from app.commands.output import emit
    from backend.library.config import EPISODES_DIR, default_data_dir
    from backend.library.generate import GenerateConfig, generate

    config = GenerateConfig.named(args.config)
    if args.tasks:
        config = replace(config, tasks=tuple(args.tasks))
    out = Path(args.out) if args.out else default_data_dir() / EPISODES_DIR / config.name
    bar = tqdm(desc=f"data generate {config.name}", unit="ep", disable=args.json, total=0)

    def progress(p: dict) -> None:
        bar.total = p["total"]
        bar.set_postfix(kept=p["kept"], last=f"{p['task']}:{p['seed']}{'' if p['success'] else ' FAIL'}")
        bar.update(1)

    try:
        manifest = generate(config, out, workers=args.workers, overwrite=args.overwrite, progress=progress)
    except (FileExistsError, ValueError) as e:
        bar.close()
        print(f"error: {e}", file=sys.stderr)
        return 2
    bar.close()
    fig = manifest["figures"]
    parts = manifest["partitions"]
    result = {
        "out": str(out), "config": manifest["config"], "tasks": manifest["tasks"], "figures": fig,
        "counts": {p: v["counts"] for p, v in parts.items()},
        "shortfall": {p: v["shortfall"] for p, v in parts.items() if v["shortfall"]},
    }
    if args.result:
        from app.commands.provenance import write_result

        write_result(args.result, result)
    lines = [f"wrote {out}  ({fig['episodes_kept']} episodes from {fig['seeds_tried']} seeds, "
             f"{fig['frames']} frames, {fig['wall_s']:.0f} s with {fig['workers']} workers)"]
    for p, v in parts.items():
        lines.append(f"  {p:<16} seeds {v['seed_range'][0]}..{v['seed_range'][1] - 1}  "
                     + "  ".join(f"{t}:{n}" for t, n in v["counts"].items()))
    bpe = fig["bytes_per_episode"]
    lines.append(f"  {fig['episodes_per_min']:.1f} episodes/min, {bpe['data_plus_videos'] / 1024:.0f} KiB per episode "
                 f"(data {bpe['data'] / 1024:.0f} KiB + videos {bpe['videos'] / 1024:.0f} KiB)")
    if result["shortfall"]:
        lines.append(f"  shortfall (expert failed too often): {result['shortfall']}")
    if args.result:
        lines.append(f"wrote {args.result}")
    emit(result, args.json, "\n".join(lines))
    return 0 if not result["shortfall"] else 1


def cmd_export(args) -> int:
    from pathlib import Path

    if args.src is None:
        return _export_library(args)

    from tqdm import tqdm

    from app.commands.output import emit
    from backend.library.generate import MANIFEST
    from backend.library.lerobot import export_episodes, is_dataset, list_episodes, read_info, write_dataset

    src = Path(args.src)
    if not is_dataset(src) and (src / MANIFEST).is_file():
        src = src / args.partition
    if not is_dataset(src):
        print(f"error: {src} is not a LeRobot v3 dataset (no meta/info.json)", file=sys.stderr)
        return 2
    n = len(list_episodes(src))
    fps = read_info(src)["fps"]
    try:
        # H.264 episodes are copied packet for packet (lossless); other streams are decoded and re-encoded once
        out = write_dataset(tqdm(export_episodes(src), total=n, desc="export", unit="ep", disable=args.json),
                            args.out, fps=fps, overwrite=args.overwrite)
    except FileExistsError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    info = read_info(out)
    result = {"src": str(src), "out": str(out), "episodes": info["total_episodes"], "frames": info["total_frames"]}
    emit(result, args.json, f"exported {result['episodes']} episodes ({result['frames']} frames) to {out}")
    return 0


def _export_library(args) -> int:
    from app.commands.output import emit
    from backend.library.lerobot import read_info
    from backend.library import Library, LibraryConfig, NotFound

    lib = Library(LibraryConfig(data_dir=args.data_dir))
    rows, _ = lib.list_episodes(task=args.task, source=args.source, limit=1 << 31)
    try:
        path, ids = lib.export_lerobot(args.out, episode_ids=[r["episode_id"] for r in rows], overwrite=args.overwrite)
    except (NotFound, FileExistsError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    info = read_info(path)
    result = {"src": str(lib.root), "out": str(path), "episodes": info["total_episodes"],
              "frames": info["total_frames"], "episode_ids": ids}
    emit(result, args.json, f"exported {result['episodes']} library episodes ({result['frames']} frames) to {path}")
    return 0

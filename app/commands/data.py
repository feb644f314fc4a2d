"""`icivla data generate`, `icivla data cache` and `icivla data export`."""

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
    g.add_argument("--episodes", nargs="*", default=[], metavar="PARTITION=N",
                   help="episodes per task of these partitions instead of the config's (the others keep theirs), "
                        "e.g. policy_train=1200 validation=20 evaluation=0")
    g.add_argument("--grasp-shift", type=float, metavar="M",
                   help="inject grasp faults of up to M metres into half the training seeds of the tasks whose "
                        "experts regrasp, so the episodes record recoveries (default: none)")
    g.add_argument("--hover-shift", type=float, metavar="M",
                   help="hold the gripper up to M metres off centre as the expert starts its descent, in the "
                        "training seeds without a grasp fault, so it records steering back (default: none)")
    g.add_argument("--seed-offset", type=int, metavar="N",
                   help="skip the first N seeds of every partition's range: scenes no run without it has")
    g.add_argument("--name", help="name of the run (default: the config's; names the default --out)")
    g.add_argument("--overwrite", action="store_true", help="replace an existing output directory when done")
    g.add_argument("--restart", action="store_true",
                   help="discard an unfinished run of another config into the same --out (a rerun of the same "
                        "config resumes it: finished episodes are kept, only the missing seeds are recorded)")
    g.add_argument("--result", help="also write the throughput/size figures to this results JSON (with provenance)")
    g.add_argument("--json", action="store_true")
    g.set_defaults(func=cmd_generate)

    c = verbs.add_parser("cache", help="decode a generated dataset's frames once, at 10 Hz, into memory-mapped numpy "
                                       "arrays for training (no video decoding during epochs)")
    c.add_argument("--src", required=True, help="a generated dir (with manifest.json) or one LeRobot v3 dataset")
    c.add_argument("--out", help="cache dir (default: <src>_cache beside it), one sub-dir per partition")
    c.add_argument("--partitions", nargs="*", help="default: policy_train retriever_train library validation")
    c.add_argument("--every", type=int, default=5, help="cache frames 0, every, 2*every, ... (5: 10 Hz)")
    c.add_argument("--cameras", nargs="*", help="default: every camera of the dataset")
    c.add_argument("--size", nargs="*", default=[], metavar="CAM=WxH", help="resize a camera, e.g. overhead=80x60")
    c.add_argument("--workers", type=int, default=2)
    c.add_argument("--overwrite", action="store_true")
    c.add_argument("--result", help="also write build time and size to this results JSON (with provenance)")
    c.add_argument("--json", action="store_true")
    c.set_defaults(func=cmd_cache)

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


def _overrides(args, config) -> dict:
    """The GenerateConfig fields the command line changes."""
    out = {}
    if args.tasks:
        out["tasks"] = tuple(args.tasks)
    if args.episodes:
        episodes = dict(config.episodes)
        for item in args.episodes:
            part, sep, n = item.partition("=")
            if not sep or not n.strip().isdigit():
                raise ValueError(f"--episodes takes PARTITION=N, got {item!r}")
            episodes[part] = int(n)
        out["episodes"] = {p: n for p, n in episodes.items() if n > 0}
    for key in ("grasp_shift", "hover_shift", "seed_offset"):
        if getattr(args, key, None) is not None:
            out[key] = getattr(args, key)
    if args.name:
        out["name"] = args.name
    return out


def cmd_generate(args) -> int:
    from dataclasses import replace
    from pathlib import Path

    from tqdm import tqdm

    from app.commands.output import emit
    from backend.library.config import EPISODES_DIR, default_data_dir
    from backend.library.generate import generate
    from backend.library.generate_config import GenerateConfig
    from backend.library.generate_work import RunLockedError, WorkDir

    config = GenerateConfig.named(args.config)
    try:
        config = replace(config, **_overrides(args, config))
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    out = Path(args.out) if args.out else default_data_dir() / EPISODES_DIR / config.name
    work = WorkDir(out)
    if work.exists() and not args.json and (work.matches(config.to_dict()) or args.restart):
        n = len(work.finished())
        print(f"resuming the unfinished run in {work.path}: {n} seeds already recorded"
              if work.matches(config.to_dict()) else f"--restart: discarding the {n} seeds of {work.path}",
              file=sys.stderr)
    bar = tqdm(desc=f"data generate {config.name}", unit="seed", disable=args.json, total=0)

    def progress(p: dict) -> None:
        bar.total = p["total"]
        bar.n = p["done"]
        bar.set_postfix(kept=p["kept"], last=f"{p['task']}:{p['seed']}{'' if p['success'] else ' FAIL'}",
                        refresh=False)
        bar.refresh()

    try:
        manifest = generate(config, out, workers=args.workers, overwrite=args.overwrite, restart=args.restart,
                            progress=progress)
    except (FileExistsError, ValueError, RunLockedError) as e:  # ConfigMismatchError is a ValueError
        bar.close()
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        bar.close()
        print(f"interrupted: the finished episodes are kept in {work.path}; run the same command again to resume",
              file=sys.stderr)
        return 130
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
             f"{fig['frames']} frames, {fig['wall_s']:.0f} s with {fig['workers']} workers"
             + (f"; {fig['episodes_resumed']} episodes from an earlier, interrupted run" if fig['episodes_resumed']
                else "") + ")"]
    for p, v in parts.items():
        lines.append(f"  {p:<16} seeds {v['seed_range'][0]}..{v['seed_range'][1] - 1}  "
                     + "  ".join(f"{t}:{n}" for t, n in v["counts"].items()))
    bpe = fig["bytes_per_episode"]
    lines.append(f"  {fig['episodes_per_min']:.1f} episodes/min recorded, "
                 f"{bpe['data_plus_videos'] / 1024:.0f} KiB per episode (data {bpe['data'] / 1024:.0f} KiB + "
                 f"videos {bpe['videos'] / 1024:.0f} KiB)")
    if result["shortfall"]:
        lines.append(f"  shortfall (expert failed too often): {result['shortfall']}")
    if args.result:
        lines.append(f"wrote {args.result}")
    emit(result, args.json, "\n".join(lines))
    return 0 if not result["shortfall"] else 1


def _parse_sizes(items: list[str]) -> dict[str, tuple[int, int]]:
    sizes = {}
    for it in items:
        cam, _, wh = it.partition("=")
        w, _, h = wh.partition("x")
        if not (cam and w.isdigit() and h.isdigit()):
            raise ValueError(f"--size takes CAM=WxH (e.g. overhead=80x60), got {it!r}")
        sizes[cam] = (int(w), int(h))
    return sizes


def cmd_cache(args) -> int:
    from tqdm import tqdm

    from app.commands.output import emit
    from backend.library.training_cache import TrainingCacheConfig, build_cache

    try:
        kw = {"partitions": tuple(args.partitions)} if args.partitions else {}
        config = TrainingCacheConfig(every=args.every, cameras=tuple(args.cameras or ()),
                                     sizes=_parse_sizes(args.size), workers=args.workers, **kw)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    bars: dict = {}

    def progress(part: str, done: int, total: int) -> None:
        bar = bars.get(part) or bars.setdefault(part, tqdm(desc=f"cache {part}", total=total, unit="ep",
                                                             disable=args.json))
        bar.n = done
        bar.refresh()
        if done == total:
            bar.close()

    try:
        summary = build_cache(args.src, config, out=args.out, overwrite=args.overwrite, progress=progress)
    except (FileExistsError, FileNotFoundError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    finally:
        for b in bars.values():
            b.close()
    if args.result:
        from app.commands.provenance import write_result

        write_result(args.result, {"training_cache": summary, "config": {
            "every": config.every, "partitions": list(config.partitions), "cameras": list(config.cameras),
            "sizes": config.sizes, "workers": config.workers}})
    lines = [f"wrote {summary['out']}: {summary['rows']} rows at every {summary['every']} frames from "
             f"{summary['episodes']} episodes, {summary['bytes'] / 2**20:.0f} MiB in {summary['build_s']:.0f} s"]
    for p, v in summary["partitions"].items():
        lines.append(f"  {p:<16} {v['episodes']:5d} episodes  {v['rows']:7d} rows  {v['bytes'] / 2**20:8.1f} MiB  "
                     f"{v['build_s']:6.1f} s")
    emit(summary, args.json, "\n".join(lines))
    return 0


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

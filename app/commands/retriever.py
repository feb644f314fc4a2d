"""`icivla retriever train | index | eval`: the RD-Encoder's mining cycles, its library index, its Recall@K report."""

from __future__ import annotations

import sys


def register(groups) -> None:
    p = groups.add_parser("retriever", help="the RD-Encoder retriever: train by mining, index the library, Recall@K")
    verbs = p.add_subparsers(dest="verb", required=True)

    t = verbs.add_parser("train", help="mining cycles on the retriever_train partition (resumable)")
    t.add_argument("--episodes", required=True, help="a generated dir (`icivla data generate` output)")
    t.add_argument("--data-dir", help="library data dir (default: $ICIVLA_DATA_DIR or ./data)")
    t.add_argument("--run-dir", help="checkpoints and log (default: <data dir>/retriever/<variant>)")
    t.add_argument("--config", default="default", choices=["default", "baby"], help="encoder size")
    t.add_argument("--max-cycles", type=int, default=5)
    t.add_argument("--epsilon", type=float, default=0.05, help="stop when fewer positives than this share change")
    t.add_argument("--epochs", type=int, default=3, help="epochs per cycle")
    t.add_argument("--batch-size", type=int, default=128)
    t.add_argument("--lr", type=float, default=1e-3)
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--threads", type=int, default=2)
    t.add_argument("--no-dtw", action="store_true", help="ablation: positive = semantic nearest neighbour")
    t.add_argument("--no-semantic-filter", action="store_true", help="ablation: DTW over the whole same-task pool")
    t.add_argument("--hard-negatives", action="store_true",
                   help="negatives the encoder confuses: semantic top-k items of the subtask with ≥ 2× the positive's "
                        "DTW, most similar first (then the phase-misaligned sample)")
    t.add_argument("--freeze-cnn-after", type=int, metavar="M",
                   help="after cycle M keep the cameras' CNNs fixed and cache their outputs: later cycles embed and "
                        "train only the heads (a fraction of a cycle's cost; default: train them every cycle)")
    t.add_argument("--no-val", action="store_true", help="skip Recall@K on validation after each cycle")
    t.add_argument("--overwrite", action="store_true", help="start the run dir afresh")
    t.add_argument("--json", action="store_true")
    t.set_defaults(func=cmd_train)

    i = verbs.add_parser("index", help="embed every library item into the library's vector column")
    i.add_argument("--checkpoint", required=True, help="a checkpoint dir (e.g. <run dir>/cycle_5)")
    i.add_argument("--data-dir")
    i.add_argument("--only-missing", action="store_true", help="only items that have no vector yet")
    i.add_argument("--json", action="store_true")
    i.set_defaults(func=cmd_index)

    e = verbs.add_parser("eval", help="Recall@K of baselines, the ladder and every cycle → results/retriever_recall")
    e.add_argument("--run-dir", required=True)
    e.add_argument("--episodes", required=True, help="the generated dir holding the validation partition")
    e.add_argument("--data-dir")
    e.add_argument("--ablation", action="append", default=[], metavar="NAME=RUN_DIR",
                   help="also score an ablation run's final cycle (repeatable)")
    e.add_argument("--out", default="results/retriever_recall", help="writes OUT.json, OUT.md, OUT.png")
    e.add_argument("--json", action="store_true")
    e.set_defaults(func=cmd_eval)


def _library(data_dir):
    from backend.library import Library, LibraryConfig

    return Library(LibraryConfig(data_dir=data_dir))


def _bar(desc, quiet, total=0, unit="it"):
    from tqdm import tqdm

    return tqdm(desc=desc, total=total, unit=unit, disable=quiet, leave=False)


def cmd_train(args) -> int:
    from pathlib import Path

    import torch

    from app.commands.output import emit
    from app.commands.provenance import provenance
    from backend.library.config import NORM_STATS_FILE
    from models.retriever.configuration_retriever import MiningConfig, RetrieverConfig
    from models.retriever.data import TRAIN_PARTITION, DemoSet, partition_demos
    from models.retriever.embedder import Embedder
    from models.retriever.errors import RetrieverError
    from models.retriever.report import EvalData
    from models.retriever.train import Validation, train_retriever
    from models.normalization import NormStats

    torch.set_num_threads(args.threads)
    try:
        cfg = MiningConfig(max_cycles=args.max_cycles, epsilon=args.epsilon, epochs_per_cycle=args.epochs,
                           batch_size=args.batch_size, lr=args.lr, seed=args.seed, threads=args.threads,
                           no_dtw=args.no_dtw, no_semantic_filter=args.no_semantic_filter,
                           hard_negatives=args.hard_negatives, freeze_cnn_after=args.freeze_cnn_after)
        lib = _library(args.data_dir)
        run_dir = Path(args.run_dir) if args.run_dir else lib.data_dir / "retriever" / cfg.variant
        stats = NormStats.load(lib.root / NORM_STATS_FILE)
        rcfg = RetrieverConfig(seed=args.seed) if args.config == "default" else RetrieverConfig.baby(seed=args.seed)
        emb = Embedder.create(rcfg, stats.proprio.low, stats.proprio.high)
        bar = _bar("load retriever_train", args.json, unit="ep")
        demos = partition_demos(args.episodes, TRAIN_PARTITION, lib.data_dir,
                                lambda i, n: (setattr(bar, "total", n), bar.update(1)))
        bar.close()
        ds = DemoSet(demos)
        table = emb.table(demos)
        val = None
        if not args.no_val:
            bar = _bar("load validation", args.json, unit="ep")
            d = EvalData.load(lib, args.episodes, emb, lambda i, n: (setattr(bar, "total", n), bar.update(1)))
            bar.close()
            val = Validation(d.bench, d.q_table, d.lib_table)
    except (FileNotFoundError, ValueError, RetrieverError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    prov = {**provenance(), "data": {"episodes": str(args.episodes), "library": str(lib.root),
                                     "anchors": len(ds), "anchor_episodes": len(ds.episodes)},
            "seeds": {"init": args.seed, "mining": args.seed}, "mining": cfg.to_dict(), "retriever": rcfg.to_dict()}
    bars = {}

    def progress(event, **info):
        if event == "train":
            key = info["cycle"]
            if key not in bars:
                bars[key] = _bar(f"cycle {key}", args.json, total=int(cfg.epochs_per_cycle * len(ds)), unit="anchor")
            bars[key].update(info["n"])
        elif event == "cycle" and info["cycle"] in bars:
            bars.pop(info["cycle"]).close()

    try:
        state = train_retriever(run_dir, emb, ds, table, cfg, val=val, provenance=prov, overwrite=args.overwrite,
                                progress=progress, log=(lambda s: None) if args.json else
                                (lambda s: print(s, file=sys.stderr)))
    except RetrieverError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    res = {"run_dir": str(run_dir), "completed": state["completed"], "stopped": state["stopped"],
           "anchors": len(ds), "base": state.get("base"), "cycles": state["cycles"]}
    last = state["cycles"][-1]["recall"] if state["cycles"] and state["cycles"][-1].get("recall") else None
    emit(res, args.json, f"{run_dir}: {state['completed']} cycles ({state['stopped']})"
                         + (f"; validation R@1 {last['recall@1']:.1f} R@5 {last['recall@5']:.1f}" if last else ""))
    return 0


def cmd_index(args) -> int:
    from app.commands.output import emit
    from models.retriever.checkpoint import load_checkpoint
    from models.retriever.errors import RetrieverError
    from models.retriever.index import index_library

    lib = _library(args.data_dir)
    try:
        emb = load_checkpoint(args.checkpoint, expect_dim=lib.config.vector_dim)
    except RetrieverError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    bar = _bar("index", args.json, unit="demo")

    def progress(n, total):
        bar.total = total
        bar.update(n)

    res = index_library(lib, emb, only_missing=args.only_missing, progress=progress,
                        note=f"retriever index {args.checkpoint}")
    bar.close()
    emit({**res, "checkpoint": args.checkpoint}, args.json,
         f"embedded {res['embedded']} of {res['total_demos']} micro-demos with {args.checkpoint}")
    return 0


def cmd_eval(args) -> int:
    from pathlib import Path

    from app.commands.output import emit
    from app.commands.provenance import provenance
    from models.retriever.checkpoint import load_checkpoint
    from models.retriever.errors import RetrieverError
    from models.retriever.report import EvalData, recall_report, write_report

    lib = _library(args.data_dir)
    try:
        ablations = dict(a.split("=", 1) for a in args.ablation)
        emb = load_checkpoint(Path(args.run_dir) / "cycle_0")
        bar = _bar("load validation", args.json, unit="ep")
        data = EvalData.load(lib, args.episodes, emb, lambda i, n: (setattr(bar, "total", n), bar.update(1)))
        bar.close()
        bar = _bar("score cycles", args.json, unit="cycle")
        result = recall_report(args.run_dir, data, ablations=ablations, progress=lambda m: bar.update(1))
        bar.close()
    except (FileNotFoundError, ValueError, RetrieverError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    paths = write_report(result, args.out, provenance())
    rows = result["rows"]
    emit({"rows": rows, "full_cycle": result["full_cycle"], "files": [str(p) for p in paths]}, args.json,
         "\n".join(f"{n:<26} R@1 {r['recall@1']:5.1f}  R@5 {r['recall@5']:5.1f}  R@10 {r['recall@10']:5.1f}  "
                   f"top-1 same subtask {r['top1_same_subtask']:5.1f}" for n, r in rows.items())
         + f"\nwrote {', '.join(str(p) for p in paths)}")
    return 0

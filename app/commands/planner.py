"""`icivla planner train | eval | plan`: the visual completion detector (trained on segmented episodes) and the
instruction planner."""

from __future__ import annotations

import sys

DEFAULT_CKPT = "data/planner/detector.safetensors"


def register(groups) -> None:
    p = groups.add_parser("planner", help="the planner: instruction → subtasks, and the visual completion detector")
    verbs = p.add_subparsers(dest="verb", required=True)

    t = verbs.add_parser("train", help="train the completion detector on a generated dir's segmented episodes")
    t.add_argument("--episodes", required=True, help="a generated dir (`icivla data generate` output)")
    t.add_argument("--cache", help="frame cache dir (default: data/planner/cache/<episodes dir name>; built once)")
    t.add_argument("--out", default=DEFAULT_CKPT, help="the checkpoint (.safetensors)")
    t.add_argument("--config", default="default", choices=["default", "baby"], help="detector size")
    t.add_argument("--train-partition", default="retriever_train")
    t.add_argument("--select-partition", default="policy_train",
                   help="held out from training: picks the best step's weights and tunes the gate")
    t.add_argument("--select-episodes", type=int, metavar="N",
                   help="tune on the select partition's first N episodes only (default: all of them)")
    t.add_argument("--steps", type=int, default=2000)
    t.add_argument("--batch-size", type=int, default=32)
    t.add_argument("--lr", type=float, default=2e-3)
    t.add_argument("--minutes", type=float, default=9.0, help="wall-clock cap of the training loop")
    t.add_argument("--eval-every", type=int, default=250)
    t.add_argument("--threads", type=int, default=1)
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--json", action="store_true")
    t.set_defaults(func=cmd_train)

    e = verbs.add_parser("eval", help="advance too early / too late on held-out episodes → results/planner")
    e.add_argument("--checkpoint", default=DEFAULT_CKPT)
    e.add_argument("--episodes", required=True)
    e.add_argument("--cache")
    e.add_argument("--partition", default="validation")
    e.add_argument("--out", default="results/planner", help="writes OUT.json and OUT.md")
    e.add_argument("--threads", type=int, default=1)
    e.add_argument("--json", action="store_true")
    e.set_defaults(func=cmd_eval)

    q = verbs.add_parser("plan", help="the ordered subtasks of an instruction")
    q.add_argument("instruction")
    q.add_argument("--data-dir", help="library data dir whose episodes may also be planned from (default: "
                                      "$ICIVLA_DATA_DIR or ./data; skipped when it holds no library)")
    q.add_argument("--json", action="store_true")
    q.set_defaults(func=cmd_plan)


def _bar(desc, quiet, total=0, unit="it"):
    from tqdm import tqdm

    return tqdm(desc=desc, total=total, unit=unit, disable=quiet, leave=False)


def _data(args, partitions, config, max_episodes=None):
    from models.planner.cache import default_planner_cache, partition_caches
    from models.planner.data import CompletionData

    cache_dir = args.cache or default_planner_cache(args.episodes)
    bars = {}

    def progress(part, i, n):
        b = bars.get(part) or bars.setdefault(part, _bar(f"cache {part}", args.json, n, "ep"))
        b.n = i
        b.refresh()

    caches = partition_caches(args.episodes, cache_dir, partitions, config, progress=progress,
                              max_episodes=max_episodes)
    for b in bars.values():
        b.close()
    return cache_dir, [CompletionData.from_caches([c], config) for c in caches]


def cmd_train(args) -> int:
    import torch

    from app.commands.output import emit
    from app.commands.provenance import provenance
    from models.planner.checkpoint import save_detector
    from models.planner.configuration_detector import DetectorConfig, DetectorTrainConfig
    from models.planner.detector import CompletionDetector
    from models.planner.evaluate import boundary_report, episode_probabilities, tune_gate
    from models.planner.train import train_detector

    torch.set_num_threads(args.threads)
    try:
        config = DetectorConfig(seed=args.seed) if args.config == "default" else DetectorConfig.baby(seed=args.seed)
        tcfg = DetectorTrainConfig(steps=args.steps, batch_size=args.batch_size, lr=args.lr,
                                   max_minutes=args.minutes, eval_every=args.eval_every, threads=args.threads,
                                   seed=args.seed)
        if args.select_episodes is not None and args.select_episodes < 1:
            raise ValueError(f"--select-episodes must be >= 1, got {args.select_episodes}")
        if args.select_partition == args.train_partition:
            raise ValueError(f"--select-partition {args.select_partition!r} is the training partition: the gate "
                             "must be tuned on episodes the detector did not train on")
        cache_dir, (train, select) = _data(args, [args.train_partition, args.select_partition], config,
                                           {args.select_partition: args.select_episodes})
    except (FileNotFoundError, FileExistsError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    det = CompletionDetector.create(config, *train.proprio_stats())
    bar = _bar("train detector", args.json, tcfg.steps, "step")

    def progress(n, loss):
        bar.update(n)
        bar.set_postfix(loss=f"{loss:.3f}", refresh=False)

    hist = train_detector(det, train, select, tcfg, progress=progress,
                          log=None if args.json else (lambda s: bar.write(s)))
    bar.close()
    probs = episode_probabilities(det, select)
    gate, table = tune_gate(select, probs)
    chosen = boundary_report(select, probs, gate)["overall"]
    prov = {**provenance(), "data": {"episodes": str(args.episodes), "cache": str(cache_dir),
                                     "train_partition": args.train_partition, "train_samples": len(train),
                                     "train_episodes": len(train.episodes),
                                     "select_partition": args.select_partition, "select_samples": len(select),
                                     "select_episodes": len(select.episodes)},
            "seeds": {"init": config.seed, "data": tcfg.seed}, "train": tcfg.to_dict(), "detector": config.to_dict(),
            "gate": gate.to_dict(), "gate_tuning": table,
            "metrics": {"best": hist["best"], "steps": hist["steps"], "stopped": hist["stopped"],
                        "train_s": hist["train_s"], "train_loss": hist["train_loss"], "select": hist["val"],
                        "select_boundaries": chosen}}
    path = save_detector(det, args.out, provenance=prov)
    best = hist["best"] or {}
    emit({"checkpoint": str(path), "steps": hist["steps"], "train_s": hist["train_s"], "best": best,
          "gate": gate.to_dict(), "select_boundaries": chosen}, args.json,
         f"wrote {path}: {hist['steps']} steps in {hist['train_s']} s ({hist['stopped']}); {args.select_partition} "
         f"BCE {best.get('loss', float('nan')):.3f} acc {100 * best.get('accuracy', 0):.1f}%; gate p > "
         f"{gate.threshold} x{gate.consecutive}: {100 * (chosen['within_10'] or 0):.0f}% of boundaries within ±10")
    return 0


def cmd_eval(args) -> int:
    import torch

    from app.commands.output import emit
    from app.commands.provenance import provenance
    from models.planner.checkpoint import load_detector, read_detector_provenance
    from models.planner.configuration_detector import GateConfig
    from models.planner.errors import DetectorCheckpointError
    from models.planner.evaluate import boundary_report, episode_probabilities
    from models.planner.report import write_report
    from models.planner.train import validate

    torch.set_num_threads(args.threads)
    try:
        det = load_detector(args.checkpoint)
        made = read_detector_provenance(args.checkpoint)
        _, (data,) = _data(args, [args.partition], det.config)
    except (DetectorCheckpointError, FileNotFoundError, FileExistsError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    probs = episode_probabilities(det, data)
    gates = {"tuned": GateConfig(**made["gate"]) if made.get("gate") else GateConfig(), "default": GateConfig()}
    result = {"checkpoint": str(args.checkpoint), "episodes": str(args.episodes), "partition": args.partition,
              "n_episodes": len(data.episodes), "frames": validate(det, data),
              "gates": {k: boundary_report(data, probs, g) for k, g in gates.items()},
              "trained_by": {k: made.get(k) for k in ("command", "commit", "data", "seeds", "metrics")},
              "provenance": provenance()}
    js, md = write_report(result, args.out)
    o = result["gates"]["tuned"]["overall"]
    emit({"json": str(js), "md": str(md), "overall": o}, args.json,
         f"wrote {js} and {md}: {o['boundaries']} boundaries, {o['missed']} missed, early {o['too_early']['n']}, "
         f"late {o['too_late']['n']}, within ±5 {100 * o['within_5']:.0f}%, ±10 {100 * o['within_10']:.0f}%")
    return 0


def cmd_plan(args) -> int:
    from app.commands.output import emit
    from models.planner.instruction import UnknownInstructionError, plan_instruction

    import os
    from pathlib import Path

    from backend.library.config import library_root

    data_dir = Path(args.data_dir or os.environ.get("ICIVLA_DATA_DIR") or "data")
    sources = []
    if library_root(data_dir).is_dir():
        from backend.library import Library, LibraryConfig
        from models.planner.library_sources import library_sources

        sources = library_sources(Library(LibraryConfig(data_dir=data_dir)))
    try:
        plan = plan_instruction(args.instruction, sources)
    except UnknownInstructionError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    emit(plan.to_dict(), args.json, f"{plan.task or plan.library_task} ({plan.source} {plan.matched!r}, score "
                                    f"{plan.score:.2f}):\n" +
         "\n".join(f"  {i + 1}. {s}" for i, s in enumerate(plan.subtasks)))
    return 0


__all__ = ["register"]

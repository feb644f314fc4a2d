"""The command line of goal-localiser training: ``icivla policy localizer``.

    run_cli(args)    # parsed ``add_arguments`` flags -> exit code

Builds (or reuses) the window caches of a generated dir's policy_train and validation partitions at the tower's image
sizes (the same cached files ``icivla policy train`` reads), trains a ``GoalLocalizer`` on policy_train, measures it
on validation and saves it with its provenance. Errors a user can fix print one line and return 2.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from dataclasses import replace
from pathlib import Path


def add_arguments(p) -> None:
    p.add_argument("--episodes", required=True, nargs="+",
                   help="generated dirs (`icivla data generate`): their policy_train partitions train, their "
                        "validation partitions measure (joined in memory)")
    p.add_argument("--data-dir", help="library data dir whose statistics cut the windows (default: $ICIVLA_DATA_DIR "
                                      "or ./data)")
    p.add_argument("--out", help="checkpoint dir (default: <data dir>/runs/goal-localizer)")
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--batch-size", type=int, default=64)
    p.add_argument("--lr", type=float, default=2e-3)
    p.add_argument("--start-weight", type=float, default=8.0,
                   help="episode-start windows drawn this many times as often (their goal is only in the overhead view)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--cache-workers", type=int, default=2, help="processes decoding the episodes' videos")
    p.add_argument("--init-from", metavar="DIR", help="go on training this localiser checkpoint")
    p.add_argument("--result", help="also write the report to this JSON (with provenance)")
    p.add_argument("--json", action="store_true")


def run_cli(args) -> int:
    import torch

    from models.policy import checkpoint as ckpt
    from models.policy.goal_localizer import GoalLocalizer, LocalizerConfig, train_localizer
    from models.policy.train_data import load_caches
    from models.policy.vision_pretrain import VisionPretrainConfig

    try:
        torch.set_num_threads(args.threads)
        data_dir = Path(args.data_dir or os.environ.get("ICIVLA_DATA_DIR") or "data")
        out = Path(args.out) if args.out else data_dir / "runs" / "goal-localizer"
        init = GoalLocalizer.from_checkpoint(args.init_from) if args.init_from else None
        cfg = LocalizerConfig() if init is None else init.cfg
        cfg = replace(cfg, train=VisionPretrainConfig(steps=args.steps, batch_size=args.batch_size, lr=args.lr,
                                                      start_weight=args.start_weight, seed=args.seed))
        train_c, val_c, data = [], [], {"episodes": [], "library": None}
        for episodes in args.episodes:
            caches = argparse.Namespace(train_cache=None, episodes=episodes, window_stride=None,
                                        cache_workers=args.cache_workers, json=args.json)
            t, _, v, _, d = load_caches(caches, cfg.tower, data_dir, need_pool=False)
            train_c.append(t), val_c.append(v)
            data = d | {"episodes": data["episodes"] + [episodes]}
        loc, report = train_localizer(train_c, val_c, cfg, progress=not args.json, init=init)
    except (ValueError, FileNotFoundError, ckpt.CheckpointError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    metrics = {k: v for k, v in report.items() if k != "history"}
    prov = ckpt.provenance(data | {"init_from": args.init_from}, {"seed": args.seed}, metrics)
    loc.save(out, prov | {"history": report.get("history", [])})
    res = {"out": str(out), **metrics}
    if args.result:
        path = Path(args.result)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.tmp")
        tmp.write_text(json.dumps(res | {"history": report.get("history", []), "provenance": prov}, indent=1,
                                  default=float) + "\n")
        tmp.replace(path)
    if args.json:
        print(json.dumps(res, default=float))
    else:
        print(f"goal localiser: {report['steps']} steps in {report['wall_s']:.0f} s; median goal error on validation "
              f"{report.get('val_goal_error_cm', float('nan')):.2f} cm (episode starts "
              f"{report.get('val_start_goal_error_cm', float('nan')):.2f} cm; the mean goal "
              f"{report.get('val_mean_goal_error_cm', float('nan')):.2f} cm) → {out}")
    return 0


__all__ = ["add_arguments", "run_cli"]

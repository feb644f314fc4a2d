"""`icivla pipeline run --config default|smoke`: data → library → retriever → planner → policy → evaluation table,
resumable stage by stage (`<data dir>/pipeline/<config>/state.json`), each stage's wall and CPU time in
`results/pipeline_<config>.json`."""

from __future__ import annotations

import json
import sys

STAGE_NAMES = ("data", "library", "retriever", "planner", "policy", "eval")  # app.pipeline.config.STAGES, without its imports


def register(groups) -> None:
    p = groups.add_parser("pipeline", help="the whole pipeline in one resumable command")
    verbs = p.add_subparsers(dest="verb", required=True)
    r = verbs.add_parser("run", help="run the stages not yet done: a rerun skips finished stages, continues an "
                                     "interrupted one and refuses a changed config (unless --restart)")
    r.add_argument("--config", default="default", choices=["default", "smoke"],
                   help="default: SingleArmGrasp, 2,540 episodes, RD-Encoder, completion detector, the no-context "
                        "policy (9,600 steps) and naive-icl / full fine-tuned from it, 50 rollouts a row with the "
                        "visual planner (93 min on 2 cores, measured 2026-12-25); smoke: a few dozen episodes, "
                        "baby models, 10 rollouts (CI)")
    r.add_argument("--data-dir", help="data dir (default: $ICIVLA_DATA_DIR or ./data); one pipeline config each")
    r.add_argument("--results-dir", default="results", help="writes pipeline_<config>.json and pipeline_<config>/")
    r.add_argument("--until", choices=STAGE_NAMES, help="stop after this stage")
    r.add_argument("--only", choices=STAGE_NAMES, help="run only this stage (its upstream stages must be done)")
    r.add_argument("--restart", action="store_true",
                   help="discard the recorded stages (and their outputs) from the first one whose config changed "
                        "on, or, if none changed, from the first stage selected to run")
    r.add_argument("--workers", type=int, help="processes for recording and rollouts (default: the config's)")
    r.add_argument("--threads", type=int, help="torch threads of the trainings (default: the config's: default 2, smoke 1)")
    r.add_argument("--json", action="store_true")
    r.set_defaults(func=cmd_run)


def cmd_run(args) -> int:
    from dataclasses import replace

    from backend.library.config import default_data_dir
    from app.pipeline import PipelineConfig, PipelineError, run_pipeline, summary_table

    try:
        config = PipelineConfig.named(args.config)
        over = {k: getattr(args, k) for k in ("workers", "threads") if getattr(args, k) is not None}
        config = replace(config, **over)
        doc = run_pipeline(config, args.data_dir or default_data_dir(), args.results_dir, until=args.until,
                           only=args.only, restart=args.restart)
    except (PipelineError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted: finished stages are kept; run the same command again to continue", file=sys.stderr)
        return 130
    if args.json:
        print(json.dumps(doc, default=float))
    else:
        print(summary_table(doc))
        print(f"→ {args.results_dir}/pipeline_{config.name}.json")
    return 0

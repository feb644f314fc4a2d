"""`icivla eval main|ablations|context-size|cycles|timeline|adapt`: the paper's tables, the long-horizon figure and
the test-time adaptation experiment, on evaluation seeds, each reproducible by one command
(results/eval/<suite>.{json,md,png})."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from models.policy.frame_names import REPLAY_FRAMES


def register(groups) -> None:
    g = groups.add_parser("eval", help="the paper's tables (closed loop, evaluation seeds) and the timeline figure")
    verbs = g.add_subparsers(dest="verb", required=True)
    for name, help_ in (("main", "no context / naive ICL / full ICI-VLA / nn-replay"),
                        ("ablations", "full, w/o masking, w/o DTW, w/o semantic filter"),
                        ("context-size", "N_e in 0..5 with the full policy"),
                        ("cycles", "the retriever of mining cycle m with the full policy")):
        p = verbs.add_parser(name, help=help_)
        _common(p)
        if name == "context-size":
            p.add_argument("--sizes", type=int, nargs="+", default=[0, 1, 2, 3, 4, 5])
        if name == "cycles":
            p.add_argument("--retriever-run", required=True, help="a retriever run dir (cycle_<m> inside)")
            p.add_argument("--cycles", type=int, nargs="+", default=[0, 1, 3, 5, 7])
        p.set_defaults(func=cmd_suite, suite=name)
    t = verbs.add_parser("timeline", help="one rollout drawn as a figure: references per step, subtask boundaries")
    t.add_argument("--variant", default="full")
    t.add_argument("--task", default="DrawerThenSort")
    t.add_argument("--seed-offset", type=int, default=0)
    t.add_argument("--checkpoint")
    t.add_argument("--retriever")
    t.add_argument("--data-dir")
    t.add_argument("--out-dir", default="results/eval")
    t.add_argument("--tracker", choices=["oracle", "visual"], default="oracle")
    t.add_argument("--tracker-checkpoint", metavar="FILE", default="data/planner/detector.safetensors")
    t.set_defaults(func=cmd_timeline)
    a = verbs.add_parser("adapt", help="test-time adaptation: unseen task variants without / with <= 5 demos in "
                                       "the library (same seeds, weights hashed before and after)")
    a.add_argument("--variants", nargs="+", help="adaptation variants (default: every one, `sim.tasks.list_variants`)")
    a.add_argument("--demos", type=int, default=5, help="demonstrations per variant put into the library (1..5)")
    a.add_argument("--teleop", nargs="*", help="variants whose first --teleop-demos demos are recorded through the "
                                               "teleop session (default: the first variant; none: --teleop)")
    a.add_argument("--teleop-demos", type=int, default=1)
    a.add_argument("--teleop-speed", type=float, default=1.0, help="teleop ticks per second / 50 (0: unpaced)")
    a.add_argument("--plan", choices=["planner", "scene"], default="planner",
                   help="what each rollout is told: the instruction planner's plan with the cell's library (the "
                        "product's path; without demos an unknown variant is 'unplanned') or the scene's own "
                        "subtasks in both cells (the demos' effect on the policy alone)")
    a.add_argument("--variant", default="full", help="the fixed policy's trained variant (or nn-replay)")
    a.add_argument("--replay-frame", choices=REPLAY_FRAMES, default="absolute",
                   help="nn-replay: how the neighbour's chunk is carried over (`icivla policy eval --help`)")
    a.add_argument("--share-subtasks", action=argparse.BooleanOptionalAction, default=True,
                   help="a subtask's windows from every task that recorded its exact instruction (default; "
                        "--no-share-subtasks: the variant's own demos only, as before the thirteenth session)")
    a.add_argument("--checkpoint", help="the policy checkpoint (default: <checkpoint root>/policy-<variant>/checkpoint)")
    _common(a, tasks=False)
    a.set_defaults(func=cmd_adapt)


def _common(p, tasks: bool = True) -> None:
    if tasks:
        p.add_argument("--task", nargs="+", default=["all"], help="task names, or 'all'")
    p.add_argument("--episodes", type=int, default=50, help="rollouts per task and cell")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--data-dir", help="library data dir (default: $ICIVLA_DATA_DIR or ./data)")
    p.add_argument("--out-dir", default="results/eval")
    p.add_argument("--checkpoint-root", help="policy runs dir (default: <data dir>/runs): "
                                             "<root>/policy-<variant>/checkpoint per cell")
    p.add_argument("--retriever", help="RD-Encoder for every cell (default: the one each policy was trained with)")
    p.add_argument("--max-steps", type=int, help="episode limit in control steps (default: the task's)")
    p.add_argument("--tracker", choices=["oracle", "visual"], default="visual",
                   help="what advances the subtask: the learned completion detector (default, the paper's tables) "
                        "or the simulator's predicates (marked oracle_subtask in the results)")
    p.add_argument("--tracker-checkpoint", metavar="FILE", default="data/planner/detector.safetensors",
                   help="the completion detector for --tracker visual (`icivla planner train`)")
    p.add_argument("--no-record", action="store_true", help="no .rrd per rollout")
    p.add_argument("--json", action="store_true")


def cmd_suite(args) -> int:
    from app.commands.policy import _data_dir, _tasks
    from app.commands.provenance import provenance
    from backend.library.config import RECORDINGS_DIR
    from backend.runtime.rollout import suites
    from models.planner.errors import DetectorCheckpointError
    from models.retriever.errors import RetrieverError

    data_dir = _data_dir(args)
    try:
        kw = {"episodes": args.episodes, "data_dir": str(data_dir), "workers": args.workers,
              "rollout": {"tracker": args.tracker,
                          "tracker_checkpoint": args.tracker_checkpoint if args.tracker == "visual" else None}
              | ({"max_steps": args.max_steps} if args.max_steps else {})}
        tasks = _tasks(args.task)
        if args.suite == "context-size":
            suite = suites.context_size_suite(tasks, sizes=tuple(args.sizes), **kw)
        elif args.suite == "cycles":
            suite = suites.cycles_suite(tasks, args.retriever_run, cycles=tuple(args.cycles), **kw)
        else:
            suite = suites.SUITES[args.suite](tasks, **kw)
        for c in suite.cells:  # no root: EvalSpec's default, <data dir>/runs/policy-<variant>/checkpoint
            if args.checkpoint_root and c.variant != "nn-replay":
                c.checkpoint = str(Path(args.checkpoint_root) / f"policy-{c.variant}" / "checkpoint")
            if args.retriever and c.retriever is None and c.variant in ("full", "naive-icl"):
                c.retriever = args.retriever
        rec = None if args.no_record else str(data_dir / RECORDINGS_DIR)
        doc = suites.run_suite(suite, args.out_dir, recordings_dir=rec, progress=not args.json,
                               provenance=provenance())
    except (ValueError, FileNotFoundError, LookupError, RetrieverError, DetectorCheckpointError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    from backend.runtime.rollout.suite_report import render_markdown

    return _report(args, doc, render_markdown, suite.name)


def cmd_adapt(args) -> int:
    from app.commands.policy import _data_dir
    from app.commands.provenance import provenance
    from backend.library.config import RECORDINGS_DIR
    from backend.runtime.rollout.adapt import AdaptSpec, run_adapt
    from backend.runtime.rollout.adapt_demos import AdaptationError
    from models.planner.errors import DetectorCheckpointError
    from models.retriever.errors import RetrieverError
    from sim.tasks import list_variants

    data_dir = _data_dir(args)
    checkpoint = args.checkpoint
    if checkpoint is None and args.checkpoint_root and args.variant != "nn-replay":
        checkpoint = str(Path(args.checkpoint_root) / f"policy-{args.variant}" / "checkpoint")
    try:
        spec = AdaptSpec(
            variants=args.variants or list_variants(), demos=args.demos, teleop=args.teleop,
            teleop_demos=args.teleop_demos, episodes=args.episodes, policy_variant=args.variant,
            checkpoint=checkpoint, retriever=args.retriever, data_dir=str(data_dir), workers=args.workers,
            rollout={"tracker": args.tracker,
                     "tracker_checkpoint": args.tracker_checkpoint if args.tracker == "visual" else None}
            | ({"max_steps": args.max_steps} if args.max_steps else {}),
            recordings_dir=None if args.no_record else str(data_dir / RECORDINGS_DIR),
            teleop_speed=args.teleop_speed or None, plan=args.plan, replay_frame=args.replay_frame,
            share_subtasks=args.share_subtasks)
        doc = run_adapt(spec, args.out_dir, progress=not args.json, provenance=provenance())
    except (ValueError, FileNotFoundError, LookupError, RetrieverError, DetectorCheckpointError,
            AdaptationError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    from backend.runtime.rollout.adapt_report import render_markdown

    return _report(args, doc, render_markdown, "adapt")


def _report(args, doc: dict, render, stem: str) -> int:
    """Print a suite's result: JSON with --json, else its markdown and where its files went."""
    if args.json:
        print(json.dumps(doc, default=float))
    else:
        print(render(doc))
        print(f"→ {Path(args.out_dir) / stem}.{{json,md,png}}")
    return 0


def cmd_timeline(args) -> int:
    from app.commands.policy import _data_dir
    from app.commands.provenance import write_result
    from backend.runtime.rollout.evaluate import EvalSpec, load_policy
    from backend.runtime.rollout.rollout import Rollout, run_rollout
    from backend.runtime.rollout.timeline_figure import draw_timeline
    from sim import EnvConfig, make_env

    data_dir = _data_dir(args)
    from backend.runtime.rollout.config import RolloutConfig
    from backend.runtime.rollout.tracker import make_tracker
    from models.planner.errors import DetectorCheckpointError

    try:
        rollout = RolloutConfig(tracker=args.tracker,
                                tracker_checkpoint=args.tracker_checkpoint if args.tracker == "visual" else None)
        spec = EvalSpec(variant=args.variant, tasks=[args.task], episodes=1, workers=1, checkpoint=args.checkpoint,
                        data_dir=str(data_dir), seed_offset=args.seed_offset, retriever=args.retriever,
                        rollout=rollout)
        seed = spec.seeds()[0]
        policy, context = load_policy(spec)
        tracker = make_tracker(spec.rollout)
    except (ValueError, FileNotFoundError, OSError, DetectorCheckpointError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    env = make_env(args.task, EnvConfig(render=False))
    try:
        res = run_rollout(env, seed, Rollout(policy, context, tracker, spec.rollout))
        subtasks = [s.instruction for s in env.episode.subtasks]
    finally:
        env.close()
    d = res.to_dict(logs=True)
    out = Path(args.out_dir)
    png = draw_timeline(d, out / f"timeline_{args.task}.png", subtasks, spec.rollout.confidence_threshold)
    write_result(str(out / f"timeline_{args.task}.json"), {"rollout": d, "subtasks": subtasks,
                                                           "variant": args.variant, "checkpoint": args.checkpoint})
    print(f"{args.task} seed {seed}: {'success' if res.success else res.failure_kind}, {res.chunks} chunks, "
          f"{res.retrievals} retrievals → {png}")
    return 0

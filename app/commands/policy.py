"""`icivla policy train | eval | diagnose`: train the text-action policy, run it in closed loop on evaluation seeds,
and measure it offline on validation windows (torch is imported only when a verb runs)."""

from __future__ import annotations

import argparse

import json
import os
import sys
from pathlib import Path

from models.policy.frame_names import REPLAY_FRAMES

EVAL_VARIANTS = ("full", "naive-icl", "no-context", "no-dtw", "no-semantic", "nn-replay")


def register(groups) -> None:
    p = groups.add_parser("policy", help="the text-action policy (in-context demos + Target Action Masking)")
    verbs = p.add_subparsers(dest="verb", required=True)
    t = verbs.add_parser("train", help="train a variant: full / naive-icl / no-context / no-dtw / no-semantic; "
                                       "resumes from <out>/checkpoint when rerun")
    from models.policy.variants import add_arguments  # torch-free: the CLI starts without torch

    add_arguments(t)
    t.set_defaults(func=cmd_train)
    from backend.runtime.rollout.config import CONFIDENCE_THRESHOLD

    e = verbs.add_parser("eval", help="closed-loop rollouts on evaluation seeds → results/policy_eval.{json,md} "
                                      "(success rate per task, 95%% Wilson interval, failure reasons, mean steps)")
    e.add_argument("--variant", required=True, choices=EVAL_VARIANTS,
                   help="a trained variant, or nn-replay (nearest-neighbour replay of library windows, no learning)")
    e.add_argument("--task", nargs="+", required=True, help="task names, or 'all'")
    e.add_argument("--episodes", type=int, default=50, help="evaluation episodes per task")
    e.add_argument("--workers", type=int, default=2, help="processes")
    e.add_argument("--checkpoint", help="policy checkpoint dir (default: <data dir>/runs/policy-<variant>/checkpoint)")
    e.add_argument("--data-dir", help="library data dir (default: $ICIVLA_DATA_DIR or ./data)")
    e.add_argument("--retriever", metavar="DIR",
                   help="RD-Encoder checkpoint or run dir (last cycle) that retrieves the context: full / naive-icl "
                        "use it instead of phase-nn; no-dtw / no-semantic need one trained with that ablation "
                        "(default: the one the policy was trained with, from its provenance)")
    e.add_argument("--rerank-top-k", type=int, metavar="K",
                   help="re-rank the RD-Encoder's K best by observation distance (default: as the policy was trained)")
    e.add_argument("--n-context", type=int, default=3, help="N_e, retrieved demos per chunk")
    e.add_argument("--confidence-threshold", type=float, default=CONFIDENCE_THRESHOLD,
                   help=f"refresh the context below this (default {CONFIDENCE_THRESHOLD}, chosen on validation seeds)")
    e.add_argument("--execution", choices=["interpolate", "hold"], default="interpolate",
                   help="how 10 Hz chunk labels become 50 Hz actions")
    e.add_argument("--retrieve", choices=["subtask", "chunk"], default="subtask",
                   help="retrieve the context per subtask (and on low confidence) or for every chunk (a policy "
                        "trained with action_reference=demo always gets every chunk)")
    e.add_argument("--execute-steps", type=int, metavar="N",
                   help="control steps of each chunk executed before the next is generated (default: the whole "
                        "chunk, k*r)")
    e.add_argument("--max-steps", type=int, help="episode limit in control steps (default: the task's)")
    e.add_argument("--tracker", choices=["oracle", "visual"], default="oracle",
                   help="what advances the subtask: the simulator's predicates, or the learned completion detector")
    e.add_argument("--tracker-checkpoint", metavar="FILE",
                   help="the completion detector for --tracker visual (`icivla planner train`; default "
                        "data/planner/detector.safetensors)")
    e.add_argument("--replay-frame", choices=REPLAY_FRAMES, default="absolute",
                   help="nn-replay: how the neighbour's chunk is carried over (recorded joint targets, its joint "
                        "motion, its gripper motion by IK, or its gripper path warped to the subtask goal that "
                        "--goal-localizer or the --checkpoint policy's goal tokens estimate, or as recorded while a gripper is open and "
                        "as its gripper motion once closed)")
    e.add_argument("--goal-localizer", metavar="DIR",
                   help="nn-replay --replay-frame goal: the goal localiser (`icivla policy localizer`) whose goal the "
                        "replayed path is warped to, instead of a --checkpoint policy's goal tokens")
    e.add_argument("--warp-min-shift", type=float, default=0.0, metavar="M",
                   help="nn-replay --replay-frame goal: an arm whose correction is under M metres is replayed as "
                        "recorded (default 0: every arm is warped)")
    e.add_argument("--replay-neighbours", type=int, default=1, metavar="N",
                   help="nn-replay: average the N nearest windows' chunks (VINN weights; default 1: the nearest)")
    e.add_argument("--share-subtasks", action=argparse.BooleanOptionalAction, default=True,
                   help="nn-replay / the retriever's context: a subtask's windows from every task that recorded its "
                        "exact instruction, not only the query's task (default; --no-share-subtasks: the query's "
                        "task only, as before the thirteenth session)")
    e.add_argument("--distance", metavar="K=V,…",
                   help="the observation distance's weights for nn-replay and --rerank-top-k, e.g. "
                        "w_overhead=1,w_wrist=4,w_proprio=1 (default 1 each)")
    e.add_argument("--gate", metavar="K=V,…",
                   help="--tracker visual: the detector's hysteresis instead of the one stored with it, e.g. "
                        "threshold=0.8,consecutive=2 (fields of GateConfig: threshold, consecutive, min_dwell, every)")
    e.add_argument("--partition", choices=["evaluation", "validation"], default="evaluation",
                   help="whose seeds: evaluation (reported results) or validation (to choose settings without "
                        "looking at the evaluation seeds)")
    e.add_argument("--seed-offset", type=int, default=0, help="first seed, counted into the partition's range")
    e.add_argument("--no-record", action="store_true", help="do not write an .rrd per rollout")
    e.add_argument("--out", default="results/policy_eval.json", help="results JSON (a .md is written beside it)")
    e.add_argument("--json", action="store_true")
    e.set_defaults(func=cmd_eval)

    d = verbs.add_parser("diagnose", help="offline on validation windows → results/policy_offline.json: action error, "
                                          "well-formed outputs, and the error with wrong contexts / swapped images")
    d.add_argument("--variant", required=True, choices=EVAL_VARIANTS)
    d.add_argument("--checkpoint", help="policy checkpoint dir (default: <data dir>/runs/policy-<variant>/checkpoint)")
    d.add_argument("--episodes", help="a generated dir (`icivla data generate`): its validation partition")
    d.add_argument("--val-cache", help="a saved WindowCache of validation windows at the policy's image sizes")
    d.add_argument("--data-dir", help="library data dir (default: $ICIVLA_DATA_DIR or ./data)")
    d.add_argument("--windows", type=int, default=200, help="validation windows measured (a seeded sample)")
    d.add_argument("--n-context", type=int, default=3)
    d.add_argument("--threads", type=int, default=2)
    d.add_argument("--out", default="results/policy_offline.json")
    d.add_argument("--json", action="store_true")
    d.set_defaults(func=cmd_diagnose)

    g = verbs.add_parser("localizer", help="train the goal localiser that --replay-frame goal warps to: cameras + "
                                           "proprio + subtask → where the grippers end the subtask")
    from models.policy.localizer_cli import add_arguments as localizer_arguments  # torch-free

    localizer_arguments(g)
    g.set_defaults(func=cmd_localizer)


def cmd_localizer(args) -> int:
    from models.policy.localizer_cli import run_cli

    return run_cli(args)


def cmd_train(args) -> int:
    from models.policy.train_cli import run_cli

    return run_cli(args)


def _data_dir(args) -> Path:
    return Path(args.data_dir or os.environ.get("ICIVLA_DATA_DIR") or "data")


def _tasks(names: list[str]) -> list[str]:
    from sim.tasks import list_tasks

    known = list_tasks()
    if names == ["all"]:
        return known
    unknown = [t for t in names if t not in known]
    if unknown:
        raise ValueError(f"unknown tasks {unknown}; known: {known}")
    return list(dict.fromkeys(names))


def _key_values(text: str | None, flag: str, example: str, number) -> dict | None:
    """``a=1,b=2`` → {"a": number("a", "1"), ...}; ValueError naming ``flag`` on anything else."""
    if not text:
        return None
    out = {}
    for part in text.split(","):
        key, sep, value = part.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"{flag}: {part!r} is not KEY=VALUE (e.g. {example})")
        key = key.strip()
        try:
            out[key] = number(key, value)
        except ValueError:
            raise ValueError(f"{flag}: {key}={value!r} is not a number") from None
    return out


def _gate(text: str | None) -> dict | None:
    """``threshold=0.8,consecutive=2`` → {"threshold": 0.8, "consecutive": 2} (ValueError on anything else)."""
    return _key_values(text, "--gate", "threshold=0.8,consecutive=2",
                       lambda k, v: float(v) if k in ("threshold", "fall_back") else int(v))


def _weights(text: str | None) -> dict | None:
    """``w_wrist=4,w_proprio=0.5`` → {"w_wrist": 4.0, "w_proprio": 0.5} (ValueError on anything else)."""
    return _key_values(text, "--distance", "w_wrist=4", lambda k, v: float(v))


def cmd_eval(args) -> int:
    from app.commands.provenance import provenance
    from backend.library.config import RECORDINGS_DIR
    from backend.runtime.rollout.config import RolloutConfig
    from backend.runtime.rollout.evaluate import EvalSpec, evaluate, summarize, write_results
    from models.planner.errors import DetectorCheckpointError
    from models.retriever.errors import RetrieverError

    try:
        data_dir = _data_dir(args)
        spec = EvalSpec(
            variant=args.variant, tasks=_tasks(args.task), episodes=args.episodes, workers=args.workers,
            checkpoint=args.checkpoint, data_dir=str(data_dir),
            rollout=RolloutConfig(n_context=args.n_context, confidence_threshold=args.confidence_threshold,
                                  execution=args.execution, execute_steps=args.execute_steps,
                                  retrieve=args.retrieve,
                                  max_steps=args.max_steps, tracker=args.tracker,
                                  tracker_checkpoint=(args.tracker_checkpoint or "data/planner/detector.safetensors")
                                  if args.tracker == "visual" else None, gate=_gate(args.gate)),
            recordings_dir=None if args.no_record else str(data_dir / RECORDINGS_DIR), seed_offset=args.seed_offset,
            retriever=args.retriever, rerank_top_k=args.rerank_top_k, replay_frame=args.replay_frame,
            partition=args.partition, distance=_weights(args.distance),
            replay_neighbours=args.replay_neighbours, share_subtasks=args.share_subtasks,
            goal_localizer=args.goal_localizer, warp_min_shift=args.warp_min_shift)
        spec.seeds()
        results = evaluate(spec, progress=not args.json)
    except (ValueError, FileNotFoundError, NotImplementedError, LookupError, RetrieverError,
            DetectorCheckpointError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    summary = summarize(results)
    path, md = write_results(summary, results, spec, args.out, provenance())
    res = {"variant": spec.variant, "out": str(path), "markdown": str(md), **summary}
    if args.json:
        print(json.dumps(res, default=float))
    else:
        for t, s in summary["tasks"].items():
            lo, hi = s["wilson95"]
            print(f"{spec.variant} {t}: {s['successes']}/{s['n']} = {s['success_rate']:.0%} "
                  f"[{lo:.2f}, {hi:.2f}]  failures {s['failure_reasons'] or '-'}  mean steps {s['mean_steps']:.0f}")
        subtask = "oracle subtask" if args.tracker == "oracle" else f"visual tracker {spec.rollout.tracker_checkpoint}"
        print(f"({subtask}) → {path}, {md}")
    return 0


def cmd_diagnose(args) -> int:
    from app.commands.provenance import provenance
    from backend.runtime.rollout.evaluate import EvalSpec, load_policy

    try:
        import torch

        torch.set_num_threads(args.threads)
        data_dir = _data_dir(args)
        spec = EvalSpec(variant=args.variant, tasks=["-"], episodes=1, workers=1, checkpoint=args.checkpoint,
                        data_dir=str(data_dir))
        policy, _ = load_policy(spec)
        from models.policy.diagnostics import diagnose, load_validation, write_diagnostics

        window_cfg = policy.cfg.window_config() if args.variant == "nn-replay" else policy.cfg
        val = load_validation(window_cfg, data_dir, episodes=args.episodes, val_cache=args.val_cache)
        from backend.runtime.rollout.pool import library_pool

        try:
            pool = library_pool(data_dir, policy.cfg if args.variant != "nn-replay" else window_cfg)
        except FileNotFoundError as e:
            if args.variant == "nn-replay":
                raise  # it replays the library: nothing to measure without one
            print(f"note: {e}; measuring without context only", file=sys.stderr)
            pool = None
        report = diagnose(policy, val, pool, n_context=args.n_context, max_windows=args.windows)
    except (ValueError, FileNotFoundError, NotImplementedError, LookupError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    report |= {"variant": args.variant, "checkpoint": str(spec.checkpoint_dir) if spec.checkpoint_dir else None}
    path = write_diagnostics(report, args.out, args.variant, provenance())
    if args.json:
        print(json.dumps(report, default=float))
    else:
        for name, c in report["conditions"].items():
            if "mae" in c:
                print(f"{args.variant} {name:>15}: action MAE {c['mae']:.4f} (joints {c['mae_joints']:.4f} rad, "
                      f"grippers {c['mae_grippers']:.4f}), change vs reference {c.get('change_vs_reference', 0):.4f}, "
                      f"well-formed {c['well_formed']}")
            else:
                print(f"{args.variant} {name:>15}: {c.get('unavailable')}")
        print(f"→ {path}")
    return 0

"""`icivla sim list` and `icivla sim expert`."""

from __future__ import annotations

import sys


def register(groups) -> None:
    p = groups.add_parser("sim", help="tasks and scripted experts")
    verbs = p.add_subparsers(dest="verb", required=True)

    ls = verbs.add_parser("list", help="list the task suite")
    ls.add_argument("--json", action="store_true")
    ls.set_defaults(func=cmd_list)

    ex = verbs.add_parser("expert", help="run one scripted expert episode")
    ex.add_argument("--task", required=True)
    ex.add_argument("--seed", type=int, default=0)
    ex.add_argument("--noise", type=float, default=0.0, help="std of joint noise on executed actions [rad]")
    ex.add_argument("--video", help="write an mp4 of the three cameras side by side")
    ex.add_argument("--json", action="store_true")
    ex.set_defaults(func=cmd_expert)

    register_eval(verbs)


def cmd_list(args) -> int:
    from app.commands.output import emit
    from sim.tasks import REGISTRY

    rows = []
    for name, cls in REGISTRY.items():
        rows.append({"name": name, "description": cls.description, "max_steps": cls.max_steps})
    human = "\n".join(f"{r['name']:<24} {r['description']}" for r in rows)
    emit({"tasks": rows}, args.json, human)
    return 0


def cmd_expert(args) -> int:
    from app.commands.output import emit
    from sim import EnvConfig, UnknownTaskError, make_env
    from sim.experts.runner import NoiseConfig, run_expert
    from tqdm import tqdm

    try:
        env = make_env(args.task, EnvConfig(render=bool(args.video)))
    except UnknownTaskError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    bar = tqdm(total=env.max_steps, desc=f"{args.task} seed {args.seed}", disable=args.json, leave=False)
    rec = run_expert(env, args.seed, NoiseConfig(joint_std=args.noise), record_images=bool(args.video),
                     on_step=lambda t, obs, info: bar.update(1))
    bar.close()
    if args.video:
        from sim.video import write_camera_video

        write_camera_video(args.video, rec.images)
    env.close()
    summary = rec.summary()
    lines = [f"{rec.task} seed {rec.seed}: {'SUCCESS' if rec.success else 'FAILED'} in {rec.steps} steps",
             f"  instruction: {rec.instruction}"]
    for s in rec.subtasks:
        lines.append(f"  [{s['start']}..{s['end']}) {s['name']}: {s['instruction']}")
    if rec.failure:
        lines.append(f"  failure: {rec.failure}")
    emit(summary, args.json, "\n".join(lines))
    return 0 if rec.success else 1


def register_eval(verbs) -> None:
    ev = verbs.add_parser("eval-experts", help="expert success rate over many seeds per task")
    ev.add_argument("--tasks", nargs="*", help="default: all")
    ev.add_argument("--seeds", type=int, default=50)
    ev.add_argument("--noise", type=float, nargs="*", default=[0.0, 0.02],
                    help="joint noise std levels [rad] on executed actions (DART-style)")
    ev.add_argument("--workers", type=int, default=2)
    ev.add_argument("--out", default="results/experts.json")
    ev.add_argument("--json", action="store_true")
    ev.set_defaults(func=cmd_eval_experts)


def cmd_eval_experts(args) -> int:
    import collections
    import time

    from tqdm import tqdm

    from app.commands.output import emit
    from app.commands.provenance import write_result
    from sim.experts.evaluate import evaluate_experts
    from sim.tasks import list_tasks

    tasks = args.tasks or list_tasks()
    seeds = range(args.seeds)
    total = len(tasks) * len(seeds) * len(args.noise)
    t0 = time.time()
    rows = []
    for r in tqdm(evaluate_experts(tasks, seeds, args.noise, args.workers), total=total, disable=args.json,
                  desc="expert episodes"):
        rows.append(r)
    table = collections.defaultdict(dict)
    for noise in args.noise:
        for t in tasks:
            rs = [r for r in rows if r["task"] == t and r["joint_std"] == noise]
            fails = sorted((r["seed"], r["failure"] or f"timeout after subtask {r['reached']}") for r in rs
                           if not r["success"])
            table[t][f"noise_{noise:g}"] = {
                "success_rate": sum(r["success"] for r in rs) / len(rs), "episodes": len(rs),
                "mean_steps": sum(r["steps"] for r in rs) / len(rs), "failures": fails[:10],
            }
    result = {"tasks": table, "seeds": args.seeds, "noise_levels": args.noise, "wall_s": round(time.time() - t0, 1)}
    write_result(args.out, result)
    lines = [f"{'task':<18}" + "".join(f"  noise {n:<6g}" for n in args.noise)]
    for t in tasks:
        lines.append(f"{t:<18}" + "".join(f"  {table[t][f'noise_{n:g}']['success_rate']:>11.0%}" for n in args.noise))
    emit(result, args.json, "\n".join(lines) + f"\nwrote {args.out}")
    return 0

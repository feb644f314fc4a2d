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

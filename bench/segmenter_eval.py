"""Segmenter against the scripted experts' subtask boundaries: F1 of boundaries matched within ±tolerance steps.

    python bench/segmenter_eval.py                      # all tasks, 6 held-out seeds × 3 noise settings → results/segmenter.json
    python bench/segmenter_eval.py --tasks SortCubes --seeds 2 --out /tmp/seg.json

Seeds start at 100: the segmenter's thresholds were tuned on seeds 0–5 and its tests use seeds 21–23. The templates
come from the task's reset at that seed (what ``subtask_templates(task, seed)`` returns; read from the env that ran
the expert), never from the expert's boundaries. An "even split"
baseline (n − 1 equally spaced boundaries) is scored the same way for scale.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import sys
import time
from collections import defaultdict

import numpy as np

from app.commands.provenance import write_result
from backend.library.partitions import VALIDATION
from backend.library.schema import EpisodeData
from backend.library.segmenter import (
    SegmenterConfig,
    boundary_scores,
    match_boundaries,
    segment_detailed,
)

NOISE = {  # name → sim.experts.runner.NoiseConfig fields
    "clean": {},
    "joint0.02": {"joint_std": 0.02},
    "joint0.03+grip0.05": {"joint_std": 0.03, "gripper_flip_prob": 0.05},
}
_ENVS: dict = {}


def _record(job):
    from sim import EnvConfig, make_env
    from sim.experts.runner import NoiseConfig, run_expert

    task, seed, noise = job
    env = _ENVS.get(task) or _ENVS.setdefault(task, make_env(task, EnvConfig(render=False)))
    rec = run_expert(env, seed, NoiseConfig(**NOISE[noise]))
    templates = [(s.name, s.instruction) for s in env.episode.subtasks]  # = subtask_templates(task, seed)
    return task, seed, noise, rec, templates


def record(jobs, workers: int):
    if workers <= 1:
        yield from map(_record, jobs)
        return
    with mp.get_context("spawn").Pool(workers) as pool:
        yield from pool.imap_unordered(_record, jobs)


def evaluate(tasks, seeds, noises, tolerance: int, workers: int, config: SegmenterConfig | None = None) -> dict:
    cfg = config or SegmenterConfig()
    counts = defaultdict(lambda: defaultdict(int))  # (group) → tp/n_pred/n_true and baseline tp
    errors = defaultdict(list)  # subtask name → signed errors [steps]
    per_task_errors = defaultdict(list)
    skipped, episodes, misses = [], 0, []
    t0 = time.time()
    for task, seed, noise, rec, templates in record([(t, s, n) for n in noises for t in tasks for s in seeds], workers):
        if not rec.success:
            skipped.append({"task": task, "seed": seed, "noise": noise, "failure": rec.failure})
            continue
        episodes += 1
        ep = EpisodeData.from_record(rec, f"{task}-{seed}-{noise}", VALIDATION)
        seg = segment_detailed(ep, templates, cfg)
        true = [s.start for s in ep.subtasks[1:]]
        pred = seg.boundaries
        n = len(ep.subtasks)
        even = [round(i * ep.length / n) for i in range(1, n)]
        tp, tp_even = match_boundaries(pred, true, tolerance), match_boundaries(even, true, tolerance)
        for group in (task, f"{task}/{noise}", f"noise/{noise}", "overall"):
            c = counts[group]
            c["tp"] += tp
            c["n_pred"] += len(pred)
            c["n_true"] += len(true)
            c["tp_even"] += tp_even
            c["episodes"] += 1
        for cue, t in zip(seg.cues, true):
            errors[cue.subtask].append(cue.frame - t)
            per_task_errors[task].append(cue.frame - t)
            if abs(cue.frame - t) > tolerance:
                misses.append({"task": task, "seed": seed, "noise": noise, "subtask": cue.subtask,
                               "predicted": cue.frame, "expert": t, "rule": cue.rule})
        print(f"{task:15s} seed {seed:3d} {noise:20s} {tp}/{len(true)} errors "
              f"{[p - t for p, t in zip(pred, true)]}", flush=True)

    def scores(c):
        s = boundary_scores(c["tp"], c["n_pred"], c["n_true"])
        s["even_split_f1"] = boundary_scores(c["tp_even"], c["n_pred"], c["n_true"])["f1"]
        s["episodes"] = c["episodes"]
        return s

    def err_summary(v):
        a = np.abs(v)
        return {"n": len(v), "mean_signed": float(np.mean(v)), "mean_abs": float(a.mean()), "max_abs": int(a.max()),
                "within_tolerance": float(np.mean(a <= tolerance))}

    per_task = {t: scores(counts[t]) | {"errors": err_summary(per_task_errors[t])}
                for t in tasks if counts[t]["episodes"]}
    return {
        "tolerance_steps": tolerance,
        "overall": scores(counts["overall"]),
        "per_task": per_task,
        "per_task_noise": {g: scores(c) for g, c in counts.items() if "/" in g and not g.startswith("noise/")},
        "per_noise": {g.split("/", 1)[1]: scores(c) for g, c in counts.items() if g.startswith("noise/")},
        "per_subtask_errors": {k: err_summary(v) for k, v in errors.items()},
        "misses": misses,
        "skipped_failed_expert_episodes": skipped,
        "setup": {"tasks": list(tasks), "seeds": list(seeds), "noise": {k: NOISE[k] for k in noises},
                  "episodes": episodes, "config": {k: v for k, v in vars(cfg).items() if k != "kinds"},
                  "kinds": [list(k) for k in cfg.kinds], "wall_s": round(time.time() - t0, 1)},
    }


def main(argv=None) -> int:
    from sim.tasks import REGISTRY

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tasks", nargs="*", default=list(REGISTRY))
    ap.add_argument("--seeds", type=int, default=6, help="number of seeds per task and noise setting")
    ap.add_argument("--first-seed", type=int, default=100)
    ap.add_argument("--noise", nargs="*", default=list(NOISE), choices=list(NOISE))
    ap.add_argument("--tolerance", type=int, default=5)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default="results/segmenter.json")
    args = ap.parse_args(argv)
    res = evaluate(args.tasks, range(args.first_seed, args.first_seed + args.seeds), args.noise, args.tolerance,
                   args.workers)
    write_result(args.out, res)
    o = res["overall"]
    print(f"overall F1 {o['f1']:.3f} (P {o['precision']:.3f} R {o['recall']:.3f}, even split {o['even_split_f1']:.3f})"
          f" over {res['setup']['episodes']} episodes → {args.out}")
    for t, s in res["per_task"].items():
        print(f"  {t:15s} F1 {s['f1']:.3f}  mean |err| {s['errors']['mean_abs']:.2f}  max {s['errors']['max_abs']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Closed-loop real-time factor: how much faster than the robot's clock one rollout runs, chunk by chunk.

    python bench/loop_bench.py --variant full --checkpoint DIR --data-dir D [--retriever R]   # → results/loop_bench.json

One evaluation-seed rollout of a trained policy with its retrieval context, exactly as ``icivla policy eval`` runs it
(headless, cameras rendered only where read — ``RolloutConfig.frame_every`` — and the .rrd written). Per chunk the
wall time of policy + retrieval + physics + rendering + recording is set against the chunk's duration on the robot,
k × r control steps at 50 Hz (0.8 s for k=8, r=5): real-time factor = robot time / wall time (target ≥ 2×). The same
rollout is repeated with an env that renders all three cameras at every control step (the UI's setting) as the
peer, so the ratio shows what rendering on demand buys. Torch threads fixed (``--threads``).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

from app.commands.provenance import write_result
from backend.runtime.rollout.config import RolloutConfig
from backend.runtime.rollout.evaluate import EvalSpec, load_policy
from backend.runtime.rollout.rollout import Rollout, run_rollout
from sim import EnvConfig, make_env
from sim.constants import CONTROL_HZ


def _one(env, seed: int, rollout: Rollout, record_dir) -> dict:
    t = time.perf_counter()
    res = run_rollout(env, seed, rollout, recordings_dir=record_dir)
    wall = time.perf_counter() - t
    robot = res.steps / CONTROL_HZ
    return {"steps": res.steps, "chunks": res.chunks, "success": res.success, "wall_s": wall, "robot_s": robot,
            "policy_s": res.policy_s, "real_time_factor": robot / wall,
            "wall_per_chunk_s": wall / max(res.chunks, 1)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--variant", default="full")
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--data-dir", required=True)
    ap.add_argument("--retriever")
    ap.add_argument("--task", default="SingleArmGrasp")
    ap.add_argument("--seed-offset", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", default="results/loop_bench.json")
    args = ap.parse_args()
    import torch

    torch.set_num_threads(args.threads)
    spec = EvalSpec(variant=args.variant, tasks=[args.task], episodes=1, workers=1, checkpoint=args.checkpoint,
                    data_dir=args.data_dir, retriever=args.retriever, seed_offset=args.seed_offset,
                    threads=args.threads)
    seed = spec.seeds()[0]
    policy, context = load_policy(spec)
    chunk_s = policy.cfg.text.chunk_len * policy.cfg.text.chunk_rate / CONTROL_HZ
    rows = {}
    with tempfile.TemporaryDirectory() as rec:
        for name, render in (("lazy_frames", False), ("render_every_step", True)):
            env = make_env(args.task, EnvConfig(render=render))
            try:
                run_rollout(env, seed, Rollout(policy, context, None, RolloutConfig()))  # warm-up (renderer, caches)
                rows[name] = _one(env, seed, Rollout(policy, context, None, RolloutConfig()), rec)
            finally:
                env.close()
    lazy, full = rows["lazy_frames"], rows["render_every_step"]
    result = {"task": args.task, "seed": seed, "variant": args.variant, "checkpoint": args.checkpoint,
              "threads": args.threads, "chunk_robot_s": chunk_s, **rows,
              "real_time_factor": lazy["real_time_factor"], "target_real_time_factor": 2.0,
              "speedup_vs_render_every_step": full["wall_s"] / lazy["wall_s"],
              "load_avg": os.getloadavg()[0]}
    write_result(args.out, result)
    for name, r in rows.items():
        print(f"{name:18s} {r['steps']} steps, {r['chunks']} chunks, wall {r['wall_s']:.2f} s "
              f"({r['wall_per_chunk_s'] * 1e3:.0f} ms/chunk vs {chunk_s * 1e3:.0f} ms robot) "
              f"→ real-time factor {r['real_time_factor']:.2f}x (policy {r['policy_s']:.2f} s)")
    print(f"load average {result['load_avg']:.1f}; wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Where one generated episode's time goes: one clean expert episode per task, stage by stage, on one core.

    python bench/generate_profile.py [--tasks T ...] [--camera-every 1 5] [--out results/generate_profile.json]

Per task (first evaluation seed, clean), each stage timed separately in CPU seconds (``time.process_time``: all
threads of this process, so other load on the machine barely counts) in one process pinned to one CPU, with Mesa
llvmpipe rasterising in the calling thread (``LP_NUM_THREADS=0``, as ``data generate``'s workers do):
  expert   expert.act() (skills + mink IK)
  physics  env.step() with rendering off (10 substeps + observation bookkeeping)
  render   the three default cameras (``env.render()``), every ``camera_every``-th control step
  encode   H.264 of the three streams at the dataset's 50 Hz (frames held between renders)
  stats    per-camera image statistics (what ``encode_episode`` computes besides the mp4s)
The load average before and after is recorded: other processes share the cores.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("LP_NUM_THREADS", "0")

import numpy as np

from backend.library.lerobot import image_stats
from backend.library.lerobot.video import VideoConfig, encode_frames
from backend.library.partitions import SEED_RANGES
from sim import EnvConfig, list_tasks, make_env
from sim.constants import CONTROL_HZ
from sim.experts import make_expert


def profile_task(task: str, seed: int, camera_every: int, video: VideoConfig) -> dict:
    env = make_env(task, EnvConfig(render=False))
    env.reset(seed)
    env.render()  # create the renderers outside the timed loop
    expert = make_expert(env)
    t = {"expert": 0.0, "physics": 0.0, "render": 0.0}
    frames: dict[str, list] = {}
    last = None
    info = env.info()
    for step in range(env.max_steps):
        a = time.process_time()
        act = expert.act()
        b = time.process_time()
        if step % camera_every == 0:
            last = env.render()
        c = time.process_time()
        for k, v in last.items():
            frames.setdefault(k, []).append(v)
        _, info = env.step(act)
        d = time.process_time()
        t["expert"] += b - a
        t["render"] += c - b
        t["physics"] += d - c
        if info["terminated"]:
            break
    env.close()
    steps = env.step_count
    with tempfile.TemporaryDirectory() as tmp:
        a = time.process_time()
        for k, v in frames.items():
            encode_frames(Path(tmp) / f"{k}.mp4", np.stack(v), CONTROL_HZ, video)
        t["encode"] = time.process_time() - a
        size = sum(p.stat().st_size for p in Path(tmp).iterdir())
    a = time.process_time()
    for v in frames.values():
        image_stats(np.stack(v))
    t["stats"] = time.process_time() - a
    return {"task": task, "seed": seed, "steps": steps, "success": bool(info["success"]),
            "renders": -(-steps // camera_every), "video_bytes": size, "unit": "CPU s",
            "seconds": {k: round(v, 3) for k, v in t.items()}, "total_s": round(sum(t.values()), 3)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", nargs="*", default=None)
    ap.add_argument("--camera-every", type=int, nargs="*", default=[1, 5])
    ap.add_argument("--preset", default="veryfast")
    ap.add_argument("--cores", type=int, default=1, help="pin to this many CPUs (0: leave the affinity alone)")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    if args.cores:
        os.sched_setaffinity(0, set(sorted(os.sched_getaffinity(0))[: args.cores]))
    video = VideoConfig(preset=args.preset)
    seed = SEED_RANGES["evaluation"].start
    load0 = os.getloadavg()[0]
    runs = []
    for every in args.camera_every:
        for task in args.tasks or list_tasks():
            r = profile_task(task, seed, every, video)
            r["camera_every"] = every
            runs.append(r)
            s = r["seconds"]
            print(f"every {every}  {task:<15} {r['steps']:4d} steps  " + "  ".join(f"{k} {v:5.2f}" for k, v in
                  s.items()) + f"  total {r['total_s']:5.2f} s  video {r['video_bytes'] // 1024} KiB", flush=True)
    summary = {}
    for every in args.camera_every:
        rs = [r for r in runs if r["camera_every"] == every]
        tot = {k: round(sum(r["seconds"][k] for r in rs), 2) for k in rs[0]["seconds"]}
        summary[f"camera_every_{every}"] = {"episodes": len(rs), "steps": sum(r["steps"] for r in rs),
                                            "seconds": tot, "total_s": round(sum(tot.values()), 2),
                                            "s_per_episode": round(sum(tot.values()) / len(rs), 2)}
        print(f"every {every}: {summary[f'camera_every_{every}']}")
    result = {"runs": runs, "summary": summary, "video": vars(video), "cores": args.cores,
              "load_avg_1m": {"start": round(load0, 2), "end": round(os.getloadavg()[0], 2),
                              "cpus": os.cpu_count()}}
    if args.out:
        from app.commands.provenance import write_result

        write_result(args.out, result)
    return 0


if __name__ == "__main__":
    sys.exit(main())

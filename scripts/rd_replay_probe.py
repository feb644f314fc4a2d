"""Probe: is the RD-Encoder's top-1 demo aligned enough in space to act on? Replays, at every chunk, the recorded
chunk (absolute joint targets) of the window the RD-Encoder ranks first for the current observation, as
nearest-neighbour replay (`nn-replay`) replays the window nearest in pixels + proprio. Nothing is trained.

    PYTHONPATH=. python3 scripts/rd_replay_probe.py --data-dir D --policy-checkpoint D/runs/policy-full/checkpoint \
        --retriever D/retriever/full/cycle_2 --detector D/planner/detector.safetensors --episodes 20 --out F.json

The probe policy reports confidence 0, so the closed loop's low-confidence rule re-retrieves for the current
observation before every chunk it keeps (``RolloutConfig`` docstring). Windows are cut as the policy's are."""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


class TopDemoReplay:
    name = "rd-replay"
    uses_context = True

    def __init__(self, chunk_rate: int):
        self.chunk_rate = chunk_rate

    def reset(self) -> None:
        pass

    def infer(self, obs, demos=()) -> dict:
        best = demos[-1]  # the context puts the best demo last, right before the query
        return {"actions": np.asarray(best.actions, np.float32), "text": "", "confidence": 0.0,
                "confidence_min": 0.0, "n_context": len(demos)}


def run(job) -> list:
    a, seeds = job
    import torch

    torch.set_num_threads(1)
    from pathlib import Path

    from backend.runtime.rollout import RetrieverContext, Rollout, RolloutConfig, run_rollout
    from backend.runtime.rollout.pool import library_pool
    from backend.runtime.rollout.tracker import make_tracker
    from models.policy.policy import TextActionPolicy
    from sim import EnvConfig, make_env

    cfg = TextActionPolicy.from_checkpoint(a["policy_checkpoint"]).cfg
    pool = library_pool(a["data_dir"], cfg)
    ctx = RetrieverContext.from_checkpoint(pool, a["retriever"], "retriever",
                                           cache_dir=Path(a["data_dir"]) / "cache" / "policy")
    tracker = {"tracker": "visual", "tracker_checkpoint": a["detector"]} if a["detector"] else {}
    rc = RolloutConfig(n_context=1, confidence_threshold=0.65, **tracker)
    rollout = Rollout(TopDemoReplay(cfg.text.chunk_rate), ctx, make_tracker(rc), rc)
    env = make_env(a["task"], EnvConfig(render=False))
    out = []
    for s in seeds:
        r = run_rollout(env, s, rollout, None).to_dict()
        out.append({"seed": s, "success": r["success"], "steps": r["steps"], "subtasks_done": r["subtasks_done"]})
    env.close()
    return out


def main() -> None:
    import multiprocessing as mp

    from backend.library.partitions import EVALUATION, partition_seeds

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data-dir", required=True)
    p.add_argument("--policy-checkpoint", required=True, help="whose window config the pool is cut with")
    p.add_argument("--retriever", required=True)
    p.add_argument("--detector", help="visual completion detector (default: the oracle subtask)")
    p.add_argument("--task", default="SingleArmGrasp")
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out")
    a = vars(p.parse_args())
    seeds = partition_seeds(EVALUATION, a["episodes"])
    t = time.time()
    with mp.get_context("spawn").Pool(a["workers"]) as pool:
        res = sorted((r for part in pool.map(run, [(a, seeds[i::a["workers"]]) for i in range(a["workers"])])
                      for r in part), key=lambda r: r["seed"])
    k = sum(r["success"] for r in res)
    doc = {"probe": "rd-replay", "args": a, "successes": k, "n": len(res),
           "mean_subtasks_done": float(np.mean([r["subtasks_done"] for r in res])), "wall_s": time.time() - t,
           "episodes": res}
    print(f"rd-replay {a['task']}: {k}/{len(res)}, mean subtasks done {doc['mean_subtasks_done']:.2f}")
    if a["out"]:
        with open(a["out"], "w") as f:
            json.dump(doc, f, indent=1)


if __name__ == "__main__":
    main()

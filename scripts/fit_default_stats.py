"""Fit the library's shipped default statistics (backend/library/defaults/) on scripted-expert episodes of the
policy-train seed range, with the same DART noise schedule as `icivla data generate`.

    python scripts/fit_default_stats.py [--per-task 4]

They let a fresh workbench cut teleoperated episodes into micro-demos before any data is generated;
`icivla library build` replaces them with statistics fitted on the generated policy-train partition.
"""

from __future__ import annotations

import argparse
import json
import time

from tqdm import tqdm

from app.commands.provenance import provenance
from backend.library import NORM_STATS_FILE, WORKSPACE_FILE
from backend.library.build import DEFAULTS_DIR
from backend.library.partitions import POLICY_TRAIN, is_noisy, partition_seeds
from models.normalization import NormStats, WorkspaceBounds
from sim import EnvConfig, list_tasks, make_env
from sim.experts.runner import NoiseConfig, run_expert


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--per-task", type=int, default=4)
    ap.add_argument("--noise", type=float, default=0.02)
    args = ap.parse_args()
    actions, proprio, grip, used = [], [], [], []
    jobs = [(t, s) for t in list_tasks() for s in partition_seeds(POLICY_TRAIN, args.per_task)]
    envs = {}
    for task, seed in tqdm(jobs, desc="expert episodes"):
        env = envs.setdefault(task, make_env(task, EnvConfig(render=False)))
        noise = NoiseConfig(joint_std=args.noise if is_noisy(seed, 0.5) else 0.0)
        rec = run_expert(env, seed, noise)
        if rec.success:
            actions.append(rec.actions), proprio.append(rec.proprio), grip.append(rec.gripper_pos)
            used.append(f"{task}:{seed}")
    meta = {"fitted_on": "scripted-expert episodes, policy_train seed range", "episodes": len(used),
            "episode_seeds": used, "made": provenance(), "date": time.strftime("%Y-%m-%d")}
    DEFAULTS_DIR.mkdir(exist_ok=True)
    NormStats.fit(actions, proprio, meta).save(DEFAULTS_DIR / NORM_STATS_FILE)
    WorkspaceBounds.fit(grip, meta=meta).save(DEFAULTS_DIR / WORKSPACE_FILE)
    print(json.dumps({"episodes": len(used), "out": str(DEFAULTS_DIR)}))


if __name__ == "__main__":
    main()

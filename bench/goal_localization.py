"""Where does each way of carrying a demo over think the cube is, from the first view of a SingleArmGrasp scene?

    python bench/goal_localization.py --library D600 --library D60 --checkpoint CK [--localizer LOC] --out results/goal_warp/localization.json

For each seed (the validation partition: nothing here is tuned on evaluation seeds), at the episode's first frame:
- **estimate**: the goal the policy at ``--checkpoint`` writes in its goal tokens for the first subtask (move above
  the cube; ``TextActionPolicy.estimate_goal``) — what goal-warped replay (``--replay-frame goal``) warps to;
- **localiser**: the same goal as a goal localiser (``--localizer``, ``icivla policy localizer``) estimates it;
- **nearest window**: the subtask-end position of the library window nearest by observation distance
  (``NNReplayPolicy``'s ranking; ``goal_warp.window_goals``) — where replaying it as recorded goes, per library.
Each is compared in the horizontal plane with the cube's position, read from the simulator for this measurement
only (the policy never sees it). The reach subtask counts as done within 2.5 cm of the cube's vertical axis.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--library", action="append", required=True, help="a data dir whose library to rank (repeat)")
    ap.add_argument("--checkpoint", help="a policy with goal tokens")
    ap.add_argument("--localizer", help="a goal localiser checkpoint")
    ap.add_argument("--seeds", type=int, default=50)
    ap.add_argument("--out", default="results/goal_warp/localization.json")
    args = ap.parse_args(argv)
    if not (args.checkpoint or args.localizer):
        ap.error("give --checkpoint (a policy with goal tokens) and/or --localizer")

    import torch

    from backend.library import NORM_STATS_FILE, library_root
    from backend.library.partitions import partition_seeds
    from backend.runtime.rollout.observation import policy_observation
    from backend.runtime.rollout.pool import library_pool
    from models.normalization import NormStats
    from models.policy.goal_warp import window_goals
    from models.policy.nn_replay import NNReplayConfig, NNReplayPolicy
    from models.policy.policy import TextActionPolicy
    from sim import EnvConfig, make_env
    from sim.constants import ROBOT_BASE_ORIGIN

    torch.set_num_threads(2)
    from models.policy.goal_localizer import GoalLocalizer

    policy = TextActionPolicy.from_checkpoint(args.checkpoint) if args.checkpoint else None
    localizer = GoalLocalizer.from_checkpoint(args.localizer) if args.localizer else None
    cfg = NNReplayConfig()
    replays = {}
    for lib in args.library:
        stats = NormStats.load(library_root(lib) / NORM_STATS_FILE)
        pool = library_pool(lib, cfg.window_config())
        replays[lib] = (NNReplayPolicy(pool, stats, cfg), window_goals(pool))
    env = make_env("SingleArmGrasp", EnvConfig(render=True))
    rows = []
    for seed in tqdm(partition_seeds("validation", args.seeds), desc="goal localisation", unit="seed"):
        obs = env.reset(seed=seed)
        arm = 0 if env.episode.params["arm"] == "left" else 1
        cube = env.state.body_pos("cube") - np.asarray(ROBOT_BASE_ORIGIN)
        o = policy_observation(obs, env.instruction, env.episode.subtasks[0].instruction)
        row = {"seed": seed, "arm": env.episode.params["arm"], "cube_xy": cube[:2].round(4).tolist()}
        if policy is not None:
            est = policy.estimate_goal(o)[arm]
            row["estimate_xy_error_m"] = float(np.linalg.norm(est[:2] - cube[:2]))
        if localizer is not None:
            est = localizer.estimate(o)[arm]
            row["localizer_xy_error_m"] = float(np.linalg.norm(est[:2] - cube[:2]))
        for lib, (nn, goals) in replays.items():
            idx = nn.index.candidates(o["instruction"], o["subtask_instruction"])
            best = int(idx[np.argmin(nn.distances(o, idx))])
            row[f"nearest_xy_error_m:{lib}"] = float(np.linalg.norm(goals[best][arm][:2] - cube[:2]))
        rows.append(row)
    env.close()

    def summary(key):
        e = np.array([r[key] for r in rows]) * 100
        return {"median_cm": float(np.median(e)), "p90_cm": float(np.percentile(e, 90)),
                "within_2.5cm": float(np.mean(e < 2.5))}

    report = {"what": __doc__.split("\n\n")[2].strip(), "checkpoint": args.checkpoint, "localizer": args.localizer,
              "seeds": len(rows), "partition": "validation",
              **({"estimate": summary("estimate_xy_error_m")} if policy is not None else {}),
              **({"localizer_estimate": summary("localizer_xy_error_m")} if localizer is not None else {}),
              "nearest_window": {lib: summary(f"nearest_xy_error_m:{lib}") for lib in replays}, "rows": rows}
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=1) + "\n")
    print(json.dumps({k: v for k, v in report.items() if k not in ("rows", "what")}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

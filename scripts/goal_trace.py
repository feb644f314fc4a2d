"""Where a goal-token policy puts its goal, chunk by chunk, in closed loop (a diagnostic of the policy rows).

    PYTHONPATH=. python scripts/goal_trace.py CHECKPOINT 400004,400005 results/trace.json [--task SingleArmGrasp]

Runs each evaluation seed as ``icivla policy eval`` does (no context, oracle subtask, lazy frames) with
``TextActionPolicy.infer`` wrapped: at every chunk it keeps the decoded goal and where the cube and both grippers
are. Per seed it writes the horizontal distance [cm] between the goal of the arm that ends nearest the cube and the
cube (the robot base frame is the world translated, ``SceneState.gripper_positions_base``, so goal − cube =
(goal − gripper) − (cube − gripper)), and the gripper's horizontal distance to the cube. The outcomes reproduce the
evaluation's (same seeds, same deterministic policy).
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch

from backend.runtime.rollout.config import RolloutConfig
from backend.runtime.rollout.rollout import Rollout, run_rollout
from backend.runtime.rollout.tracker import make_tracker
from models.policy.action_frame import gripper_positions
from models.policy.policy import TextActionPolicy
from sim import EnvConfig, make_env
from sim.constants import ARMS, gripper_site


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("checkpoint")
    ap.add_argument("seeds", help="comma-separated evaluation seeds")
    ap.add_argument("out")
    ap.add_argument("--task", default="SingleArmGrasp")
    ap.add_argument("--object", default="cube", help="the body whose position the goal is compared with")
    args = ap.parse_args()
    torch.set_num_threads(1)
    policy = TextActionPolicy.from_checkpoint(args.checkpoint)
    if not policy.n_goal:
        raise SystemExit(f"{args.checkpoint}: this policy writes no goal tokens")
    env = make_env(args.task, EnvConfig(render=False))
    chunks: list[tuple[np.ndarray, np.ndarray]] = []
    infer = policy.infer

    def traced(obs, demos=(), goal=None):
        out = infer(obs, demos, goal)
        grip_base = gripper_positions(np.asarray(obs["proprio"], np.float64))
        grip_world = np.stack([env.data.site(gripper_site(a)).xpos for a in ARMS])
        chunks.append((out["goal"] - grip_base, env.data.body(args.object).xpos - grip_world))
        return out

    policy.infer = traced
    cfg = RolloutConfig(n_context=0)
    rollout = Rollout(policy, None, make_tracker(cfg), cfg)
    res = {}
    for seed in (int(s) for s in args.seeds.split(",")):
        chunks.clear()
        r = run_rollout(env, seed, rollout).to_dict()
        goal, obj = (np.array(x) for x in zip(*chunks))
        arm = int(np.argmin(np.linalg.norm(obj[-1, :, :2], axis=-1)))
        res[seed] = {"success": r["success"], "failure": r["failure"], "steps": r["steps"], "arm": arm,
                     "goal_off_cm_per_chunk": np.round(100 * np.linalg.norm((goal - obj)[:, arm, :2], axis=-1),
                                                       1).tolist(),
                     "grip_cube_xy_cm_per_chunk": np.round(100 * np.linalg.norm(obj[:, arm, :2], axis=-1), 1).tolist()}
        print(seed, r["success"], r["steps"], res[seed]["goal_off_cm_per_chunk"], flush=True)
    with open(args.out, "w") as f:
        json.dump(res, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

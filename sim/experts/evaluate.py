"""Expert success over many seeds per task, in parallel worker processes."""

from __future__ import annotations

import multiprocessing as mp
from dataclasses import dataclass


@dataclass
class EvalJob:
    task: str
    seed: int
    joint_std: float


def _run(job: EvalJob) -> dict:
    from sim import EnvConfig, make_env
    from sim.experts.runner import NoiseConfig, run_expert

    env = _ENVS.get(job.task)
    if env is None:
        env = _ENVS[job.task] = make_env(job.task, EnvConfig(render=False))
    rec = run_expert(env, job.seed, NoiseConfig(joint_std=job.joint_std))
    return {"task": job.task, "seed": job.seed, "joint_std": job.joint_std, "success": rec.success,
            "failure": rec.failure, "steps": rec.steps, "reached": sum(s["end"] is not None for s in rec.subtasks)}


_ENVS: dict = {}


def evaluate_experts(tasks: list[str], seeds: range, joint_stds: list[float], workers: int = 2, progress=None):
    """Yield one result dict per (task, seed, noise) as workers finish."""
    jobs = [EvalJob(t, s, n) for n in joint_stds for t in tasks for s in seeds]
    if workers <= 1:
        for j in jobs:
            yield _run(j)
        return
    with mp.get_context("spawn").Pool(workers) as pool:
        yield from pool.imap_unordered(_run, jobs, chunksize=4)

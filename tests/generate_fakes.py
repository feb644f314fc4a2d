"""A fake recorder for `generate`'s scheduler tests: no simulation, 6-frame episodes whose actions encode the seed."""

from __future__ import annotations

import time

import numpy as np

from backend.library.generate import RecordJob
from backend.library.generate_config import GenerateConfig
from backend.library.lerobot import encode_episode
from backend.library.partitions import PARTITIONS, SEED_RANGES
from backend.library.schema import EpisodeData, SubtaskSpan

SMALL_CAMS = {"overhead": (64, 48), "wrist_left": (48, 36), "wrist_right": (48, 36)}  # (width, height) [px]


def fake_record(job: RecordJob) -> dict:
    """Fails every third seed of a range (its first included); a success is a 6-frame episode whose actions encode
    the seed."""
    if (job.seed - SEED_RANGES[job.partition].start) % 3 == 0:
        return {"job": job, "success": False, "failure": "fake failure", "steps": 6, "encoded": None}
    t = 6
    ep = EpisodeData(
        episode_id=f"{job.task}-expert-{job.seed:06d}", task=job.task, source="expert", partition=job.partition,
        instruction=f"do {job.task}", subtasks=[SubtaskSpan("all", "do it all", 0, t)],
        actions=np.full((t, 14), job.seed, np.float32), proprio=np.zeros((t, 14), np.float32),
        gripper_pos=np.zeros((t, 2, 3), np.float32), images={"overhead": np.zeros((t, 16, 16, 3), np.uint8)},
        executed=np.full((t, 14), job.seed + job.joint_std, np.float32), seed=job.seed)
    return {"job": job, "success": True, "failure": None, "steps": t,
            "encoded": encode_episode(ep, job.shard_dir, job.video)}


def fake_config(n: int, **kw) -> GenerateConfig:
    return GenerateConfig(name="fake", tasks=("SingleArmGrasp", "DualArmLift"), episodes={p: n for p in PARTITIONS},
                          **kw)


def slow_fake_record(job: RecordJob) -> dict:
    time.sleep(0.2)
    return fake_record(job)

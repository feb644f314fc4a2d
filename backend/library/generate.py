"""Record scripted-expert episodes for every task into the five partitions, as LeRobot v3 datasets.

    summary = generate(GenerateConfig.tiny(), "data/episodes/tiny", workers=2)

Layout of the output directory (one LeRobot v3 dataset per partition, plus a manifest)::

    <out>/manifest.json
    <out>/policy_train/   <out>/retriever_train/   <out>/library/   <out>/validation/   <out>/evaluation/

Seeds come from each partition's own fixed range (``partitions.SEED_RANGES``), in order from its start; a seed whose
expert fails is dropped and the next seed of the range is tried, so the episodes kept are the first successful seeds
of the range — the same on every run, and a larger run only adds seeds. Training partitions run DART-style Gaussian
noise on the executed joint targets for a fraction of their seeds (labels stay the expert's corrective actions);
evaluation always runs clean.

Workers record and encode episodes in parallel (one MuJoCo env per task per worker); the parent appends their
encoded episodes, sorted by (task, seed), to each partition's dataset. Everything is built in a hidden sibling
directory and renamed to ``<out>`` at the end, so a killed run leaves no partial dataset at ``<out>``.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Callable

from backend.library.atomic_dir import move_into_place, partial_dir, remove_stale_partials
from backend.library.lerobot import DatasetWriter, EncodedEpisode, VideoConfig, dataset_bytes, encode_episode
from backend.library.partitions import (
    EVALUATION, LIBRARY, PARTITIONS, POLICY_TRAIN, RETRIEVER_TRAIN, SEED_RANGES, VALIDATION, check_disjoint, is_noisy,
    partition_seeds,
)
from backend.library.schema import EXPERT, EpisodeData

MANIFEST = "manifest.json"


@dataclass
class GenerateConfig:
    """How many expert episodes to record, and how.

    Args:
        name: names the default output directory (``<data dir>/episodes/<name>``).
        tasks: task names; empty = every registered task.
        episodes: partition → successful episodes per task.
        joint_std: DART noise on executed arm joint targets [rad] for the noisy seeds.
        noise_fraction: share of seeds of a noisy partition that run with noise (the rest run clean).
        noisy_partitions: partitions whose episodes get noise. Evaluation never does.
        max_tries_per_episode: seeds tried per wanted episode before a (task, partition) gives up.
        camera_sizes: camera → (width, height) [px]; None keeps EnvConfig's defaults.
        video: how camera frames are encoded.
    """

    name: str = "full"
    tasks: tuple[str, ...] = ()
    episodes: dict[str, int] = field(default_factory=lambda: {
        POLICY_TRAIN: 120, RETRIEVER_TRAIN: 60, LIBRARY: 60, VALIDATION: 20, EVALUATION: 40})
    joint_std: float = 0.02
    noise_fraction: float = 0.5
    noisy_partitions: tuple[str, ...] = (POLICY_TRAIN, RETRIEVER_TRAIN)
    max_tries_per_episode: float = 3.0
    camera_sizes: dict[str, tuple[int, int]] | None = None
    video: VideoConfig = field(default_factory=VideoConfig)

    def __post_init__(self):
        unknown = set(self.episodes) - set(PARTITIONS)
        if unknown:
            raise ValueError(f"unknown partitions {sorted(unknown)}; known: {PARTITIONS}")
        if any(n < 0 for n in self.episodes.values()):
            raise ValueError(f"episode counts must be >= 0, got {self.episodes}")
        if EVALUATION in self.noisy_partitions:
            raise ValueError("evaluation episodes always run clean; remove it from noisy_partitions")
        if set(self.noisy_partitions) - set(PARTITIONS):
            raise ValueError(f"unknown noisy partitions {self.noisy_partitions}")
        if self.joint_std < 0 or not 0 <= self.noise_fraction <= 1:
            raise ValueError("joint_std must be >= 0 and noise_fraction in [0, 1]")
        if self.max_tries_per_episode < 1:
            raise ValueError("max_tries_per_episode must be >= 1")
        for p, n in self.episodes.items():
            if n * self.max_tries_per_episode + 2 > len(SEED_RANGES[p]):
                raise ValueError(f"{p}: {n} episodes could need more seeds than its range holds")

    @classmethod
    def full(cls) -> "GenerateConfig":
        """300 episodes per task over the partitions (~2100 in all)."""
        return cls()

    @classmethod
    def bench(cls) -> "GenerateConfig":
        """2 episodes per task (one noisy policy_train, one clean evaluation) over every task: the throughput run."""
        return cls(name="bench", episodes={POLICY_TRAIN: 1, EVALUATION: 1})

    @classmethod
    def tiny(cls) -> "GenerateConfig":
        """1 episode per partition of the two shortest tasks, for CI and a first look."""
        return cls(name="tiny", tasks=("SingleArmGrasp", "DualArmLift"), episodes={p: 1 for p in PARTITIONS})

    @classmethod
    def named(cls, name: str) -> "GenerateConfig":
        makers = {"tiny": cls.tiny, "bench": cls.bench, "full": cls.full}
        if name not in makers:
            raise ValueError(f"config must be one of {sorted(makers)}, got {name!r}")
        return makers[name]()

    def task_list(self) -> list[str]:
        from sim.tasks import list_tasks

        known = list_tasks()
        tasks = list(self.tasks) or known
        unknown = [t for t in tasks if t not in known]
        if unknown:
            raise ValueError(f"unknown tasks {unknown}; known: {known}")
        return tasks

    def noisy(self, partition: str, seed: int) -> bool:
        return partition in self.noisy_partitions and self.joint_std > 0 and is_noisy(seed, self.noise_fraction)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["tasks"] = list(self.tasks)
        d["noisy_partitions"] = list(self.noisy_partitions)
        return d


def episode_id(task: str, seed: int, source: str = EXPERT) -> str:
    return f"{task}-{source}-{seed:06d}"


# --- worker side ------------------------------------------------------------------------------------------------


@dataclass
class RecordJob:
    task: str
    seed: int
    partition: str
    joint_std: float
    shard_dir: str
    camera_sizes: dict[str, tuple[int, int]] | None
    video: VideoConfig


_ENVS: dict = {}  # (task, camera sizes) → env, per worker process; the most recent few only
_MAX_ENVS = 2


def record_episode(job: RecordJob) -> dict:
    """Run the expert for one seed; on success encode its cameras under ``job.shard_dir``.

    Returns {"job", "success", "failure", "steps", "seconds", "encoded" (EncodedEpisode or None)}.
    """
    from sim import EnvConfig, make_env
    from sim.experts.runner import NoiseConfig, run_expert

    t0 = time.perf_counter()
    key = (job.task, tuple(sorted((job.camera_sizes or {}).items())))
    env = _ENVS.pop(key, None)
    if env is None:
        cfg = EnvConfig(camera_sizes=dict(job.camera_sizes)) if job.camera_sizes else EnvConfig()
        env = make_env(job.task, cfg)
    _ENVS[key] = env  # most recently used last
    while len(_ENVS) > _MAX_ENVS:
        _ENVS.pop(next(iter(_ENVS))).close()
    out = {"job": job, "success": False, "failure": None, "steps": 0, "encoded": None}
    try:
        rec = run_expert(env, job.seed, NoiseConfig(joint_std=job.joint_std), record_images=True)
    except Exception as e:  # a physics blow-up or an expert error loses this seed, not the run
        out.update(failure=f"{type(e).__name__}: {e}", seconds=time.perf_counter() - t0)
        return out
    out.update(success=rec.success, failure=rec.failure, steps=rec.steps)
    if rec.success:
        ep = EpisodeData.from_record(rec, episode_id(job.task, job.seed), job.partition)
        out["encoded"] = encode_episode(ep, job.shard_dir, job.video)
    out["seconds"] = time.perf_counter() - t0
    return out


# --- parent side ------------------------------------------------------------------------------------------------


@dataclass
class _Slot:
    """Seeds of one (task, partition): wanted successes, the next seed offset, what came back."""

    task: str
    partition: str
    wanted: int
    max_tries: int
    next_offset: int = 0
    pending: int = 0
    kept: dict[int, EncodedEpisode] = field(default_factory=dict)
    failed: dict[int, str] = field(default_factory=dict)

    def needs_more(self) -> bool:
        return len(self.kept) + self.pending < self.wanted and self.next_offset < self.max_tries


def generate(config: GenerateConfig, out_dir: str | Path, workers: int = 2, overwrite: bool = False,
             progress: Callable[[dict], None] | None = None,
             record: Callable[[RecordJob], dict] = record_episode) -> dict:
    """Record, encode and write every partition; returns the manifest (also written to ``<out>/manifest.json``)
    plus throughput figures under "figures".

    ``progress`` is called once per finished seed with {"done", "total", "kept", "task", "seed", "success"}.
    ``record`` runs one seed (a module-level function, so worker processes can import it); tests pass a fake.
    """
    out = Path(out_dir)
    if out.exists() and not overwrite:
        raise FileExistsError(f"{out} exists; pass overwrite=True to replace it")
    tasks = config.task_list()
    out.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_partials(out)
    staging = partial_dir(out)
    shards = staging / ".shards"
    shards.mkdir(parents=True)
    t0 = time.perf_counter()
    load0 = os.getloadavg()[0]
    try:
        slots = [_Slot(t, p, n, math.ceil(n * config.max_tries_per_episode) + 2)
                 for t in tasks for p in PARTITIONS if (n := config.episodes.get(p, 0)) > 0]
        steps, record_s = _run_jobs(config, slots, shards, workers, progress, record)
        gen_s = time.perf_counter() - t0
        manifest = _write_partitions(config, tasks, slots, staging)
        shutil.rmtree(shards, ignore_errors=True)
        wall_s = time.perf_counter() - t0
        kept = sum(len(s.kept) for s in slots)
        sizes = {p: dataset_bytes(staging / p) for p in PARTITIONS if (staging / p).exists()}
        data_b = sum(s["data"] for s in sizes.values())
        video_b = sum(s["videos"] for s in sizes.values())
        meta_b = sum(s["meta"] for s in sizes.values())
        manifest["figures"] = {
            "workers": workers, "episodes_kept": kept, "seeds_tried": sum(s.next_offset for s in slots),
            "frames": steps, "wall_s": round(wall_s, 2), "record_s": round(gen_s, 2),
            "write_s": round(wall_s - gen_s, 2), "worker_episode_s_sum": round(record_s, 2),
            "episodes_per_min": round(kept / wall_s * 60, 2) if wall_s > 0 else None,
            "frames_per_s": round(steps / wall_s, 1) if wall_s > 0 else None,
            "bytes": {"data": data_b, "videos": video_b, "meta": meta_b},
            "bytes_per_episode": {"data": data_b // max(kept, 1), "videos": video_b // max(kept, 1),
                                  "data_plus_videos": (data_b + video_b) // max(kept, 1)},
            "bytes_per_frame_data_plus_videos": round((data_b + video_b) / max(steps, 1), 1),
            # other processes on the machine slow recording down; the 1-min load average says how busy it was
            "load_avg_1m": {"start": round(load0, 2), "end": round(os.getloadavg()[0], 2),
                            "cpus": os.cpu_count()},
        }
        (staging / MANIFEST).write_text(json.dumps(manifest, indent=2) + "\n")
        move_into_place(staging, out, overwrite)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return manifest


def _run_jobs(config, slots, shards, workers, progress, record) -> tuple[int, float]:
    """Run seeds until every slot has its episodes or has used up its tries. Returns (frames kept, worker s)."""
    done = frames = 0
    worker_s = 0.0

    def next_job(slot: _Slot) -> RecordJob:
        seed = partition_seeds(slot.partition, 1, slot.next_offset)[0]
        slot.next_offset += 1
        slot.pending += 1
        return RecordJob(slot.task, seed, slot.partition,
                         config.joint_std if config.noisy(slot.partition, seed) else 0.0,
                         str(shards / f"{slot.task}-{seed:06d}"), config.camera_sizes, config.video)

    def finish(slot: _Slot, r: dict) -> None:
        nonlocal done, frames, worker_s
        slot.pending -= 1
        done += 1
        worker_s += r.get("seconds", 0.0)
        job = r["job"]
        if r["success"]:
            slot.kept[job.seed] = r["encoded"]
            frames += r["encoded"].episode.length
        else:
            slot.failed[job.seed] = r["failure"] or f"no success within {r['steps']} steps"
            shutil.rmtree(job.shard_dir, ignore_errors=True)
        if progress is not None:
            total = done + sum(s.pending for s in slots) + sum(max(s.wanted - len(s.kept) - s.pending, 0)
                                                               for s in slots if s.next_offset < s.max_tries)
            progress({"done": done, "total": total, "kept": sum(len(s.kept) for s in slots), "task": job.task,
                      "seed": job.seed, "success": r["success"]})

    if workers <= 1:
        for slot in slots:
            while slot.needs_more():
                finish(slot, record(next_job(slot)))
        return frames, worker_s

    pool = ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn"))
    try:
        running = {}
        for slot in slots:  # all wanted seeds up front, task by task; top-ups follow as failures come back
            while slot.needs_more():
                running[pool.submit(record, next_job(slot))] = slot
        while running:
            finished, _ = wait(running, return_when=FIRST_COMPLETED)
            for fut in finished:
                slot = running.pop(fut)
                finish(slot, fut.result())
                while slot.needs_more():
                    running[pool.submit(record, next_job(slot))] = slot
    finally:
        # On an error, drop the queued seeds and wait only for the ones running (they write under ``shards``).
        pool.shutdown(wait=True, cancel_futures=True)
    return frames, worker_s


def _write_partitions(config: GenerateConfig, tasks: list[str], slots: list[_Slot], staging: Path) -> dict:
    by_part = {p: [s for s in slots if s.partition == p] for p in PARTITIONS}
    check_disjoint({p: [seed for s in ss for seed in s.kept] for p, ss in by_part.items()})
    parts = {}
    for p in PARTITIONS:
        order = [(tasks.index(s.task), seed, s.kept[seed]) for s in by_part[p] for seed in s.kept]
        order.sort(key=lambda x: (x[0], x[1]))
        ids = [enc.episode.episode_id for _, _, enc in order]
        if order:
            with DatasetWriter(staging / p, fps=order[0][2].episode.fps, atomic=False) as w:
                for _, _, enc in order:
                    w.add_encoded(enc)
        r = SEED_RANGES[p]
        parts[p] = {
            "dataset": p if order else None,
            "seed_range": [r.start, r.stop],  # [start, stop)
            "episode_ids": ids,
            "counts": {s.task: len(s.kept) for s in by_part[p]},
            "wanted_per_task": config.episodes.get(p, 0),
            "seeds": {s.task: sorted(s.kept) for s in by_part[p]},
            "noisy_seeds": {s.task: sorted(x for x in s.kept if config.noisy(p, x)) for s in by_part[p]},
            "failed_seeds": {s.task: {str(k): v for k, v in sorted(s.failed.items())} for s in by_part[p] if s.failed},
            "shortfall": {s.task: s.wanted - len(s.kept) for s in by_part[p] if len(s.kept) < s.wanted},
        }
    return {"config": config.to_dict(), "tasks": tasks, "partitions": parts,
            "seed_rule": "partition = the range holding the seed (backend.library.partitions.partition_of)",
            "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}


def read_manifest(out_dir: str | Path) -> dict:
    return json.loads((Path(out_dir) / MANIFEST).read_text())


__all__ = ["GenerateConfig", "MANIFEST", "RecordJob", "episode_id", "generate", "read_manifest",
           "record_episode"]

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

Resumable: workers record and encode episodes in parallel (one MuJoCo env per task per worker); the parent commits
each finished seed to a work directory beside ``<out>`` (``generate_work``: one directory per episode, renamed into
place whole). A run that stops (Ctrl-C, kill -9, an error) keeps every finished seed, and the next call with the same
config records only the missing ones; another config is refused. When every seed is in, the partitions are written,
sorted by (task, seed), into a hidden sibling directory renamed to ``<out>``, so ``<out>`` is complete or absent.

Cameras run at 10 Hz by default (``camera_every=5``, the chunk rate the models read): frame t of the 50 Hz episode
shows the image rendered at t - t % 5, and only those frames are rendered — most of an episode's time otherwise.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Callable

from backend.library.atomic_dir import move_into_place, partial_dir, remove_stale_partials
from backend.library.generate_config import GenerateConfig
from backend.library.generate_work import ConfigMismatchError, RunLockedError, WorkDir
from backend.library.worker_process import die_with_parent
from backend.library.lerobot import DatasetWriter, VideoConfig, dataset_bytes, encode_episode
from backend.library.partitions import PARTITIONS, SEED_RANGES, check_disjoint, partition_of
from backend.library.schema import EXPERT, FPS, EpisodeData

MANIFEST = "manifest.json"


def episode_id(task: str, seed: int, source: str = EXPERT) -> str:
    return f"{task}-{source}-{seed:06d}"


# --- worker side ------------------------------------------------------------------------------------------------


@dataclass
class RecordJob:
    task: str
    seed: int
    partition: str
    joint_std: float
    shard_dir: str  # where the episode's mp4s go (a temporary directory the parent renames into place)
    camera_sizes: dict[str, tuple[int, int]] | None
    video: VideoConfig
    camera_every: int = 5
    grasp_shift: float = 0.0  # the grasp fault's largest offset [m]; 0: none
    hover_shift: float = 0.0  # the hover fault's largest offset [m]; 0: none


_ENVS: dict = {}  # (task, camera sizes) → env, per worker process; the most recent few only
_MAX_ENVS = 2


def record_episode(job: RecordJob) -> dict:
    """Run the expert for one seed; on success encode its cameras under ``job.shard_dir``.

    Returns {"job", "success", "failure", "steps", "seconds" (wall), "stages" (CPU s: make_env = building the task's
    env, once per worker; simulate = expert + physics + rendering; encode = mp4s + image stats), "encoded"
    (EncodedEpisode or None)}.
    """
    # Mesa llvmpipe rasterises these 96-160 px frames in the calling thread (0) just as fast; its default (a thread
    # per core) only adds contention between the workers: ~10-20% more CPU per frame here. Read when GL starts.
    os.environ.setdefault("LP_NUM_THREADS", "0")
    from sim import EnvConfig, make_env
    from sim.experts.runner import NoiseConfig, run_expert

    t0, c0 = time.perf_counter(), time.process_time()
    key = (job.task, tuple(sorted((job.camera_sizes or {}).items())))
    env = _ENVS.pop(key, None)
    if env is None:  # run_expert renders only the frames it records (render=False: step() renders nothing)
        cfg = EnvConfig(render=False, **({"camera_sizes": dict(job.camera_sizes)} if job.camera_sizes else {}))
        env = make_env(job.task, cfg)
        env.reset(job.seed)
        env.render()  # compile the scene and open the GL context here, outside the episode's own figures
    _ENVS[key] = env  # most recently used last
    while len(_ENVS) > _MAX_ENVS:
        _ENVS.pop(next(iter(_ENVS))).close()
    c1 = time.process_time()
    out = {"job": job, "success": False, "failure": None, "steps": 0, "encoded": None}
    try:
        noise = NoiseConfig(joint_std=job.joint_std, grasp_shift=job.grasp_shift, hover_shift=job.hover_shift)
        rec = run_expert(env, job.seed, noise, record_images=True, camera_every=job.camera_every)
    except Exception as e:  # a physics blow-up or an expert error loses this seed, not the run
        out.update(failure=f"{type(e).__name__}: {e}", seconds=time.perf_counter() - t0)
        return out
    c2 = time.process_time()
    out.update(success=rec.success, failure=rec.failure, steps=rec.steps, grasp_faults=rec.grasp_faults,
               hover_faults=rec.hover_faults)
    if rec.success:
        ep = EpisodeData.from_record(rec, episode_id(job.task, job.seed), job.partition)
        out["encoded"] = encode_episode(ep, job.shard_dir, job.video)
    c3 = time.process_time()
    out["seconds"] = time.perf_counter() - t0
    # CPU seconds (this process; llvmpipe renders on this thread), so other load on the machine does not count
    out["stages"] = {"make_env": round(c1 - c0, 3), "simulate": round(c2 - c1, 3), "encode": round(c3 - c2, 3)}
    return out


# --- parent side ------------------------------------------------------------------------------------------------


@dataclass
class _Slot:
    """Seeds of one (task, partition), by offset into the partition's range: what is known, what is running."""

    task: str
    partition: str
    wanted: int
    max_tries: int
    done: dict[int, bool] = field(default_factory=dict)  # offset → success (this run or an earlier one)
    failures: dict[int, str] = field(default_factory=dict)  # offset → why it failed
    pending: set[int] = field(default_factory=set)
    resumed: set[int] = field(default_factory=set)  # offsets an earlier call recorded
    first: int = 0  # offset of the first seed of the range this run uses (GenerateConfig.seed_offset)

    def seed(self, offset: int) -> int:
        return SEED_RANGES[self.partition].start + self.first + offset

    def next_offset(self) -> int | None:
        """The lowest offset not known or running that could still be needed: fewer than ``wanted`` seeds before it
        succeeded or are still running. Taking seeds in this order keeps the first ``wanted`` successes of the range,
        however the work was split between runs."""
        hopeful = 0
        for o in range(self.max_tries):
            if hopeful >= self.wanted:
                return None
            if o in self.done:
                hopeful += self.done[o]
            elif o in self.pending:
                hopeful += 1
            else:
                return o
        return None

    def kept(self) -> list[int]:
        """Seeds kept: the first ``wanted`` successes in range order."""
        return [self.seed(o) for o in sorted(self.done) if self.done[o]][: self.wanted]

    def tried(self) -> list[int]:
        """Offsets of the seeds that decided the outcome: up to the last kept one (all tries if short)."""
        kept = [o for o in sorted(self.done) if self.done[o]][: self.wanted]
        last = kept[-1] if len(kept) == self.wanted and kept else self.max_tries - 1
        return [o for o in sorted(self.done) if o <= last]


def generate(config: GenerateConfig, out_dir: str | Path, workers: int = 2, overwrite: bool = False,
             restart: bool = False, progress: Callable[[dict], None] | None = None,
             record: Callable[[RecordJob], dict] = record_episode) -> dict:
    """Record, encode and write every partition; returns the manifest (also written to ``<out>/manifest.json``)
    plus throughput figures under "figures".

    Resumes an interrupted run of the same config into the same ``out_dir`` (module docstring); raises
    ``ConfigMismatchError`` for an unfinished run of another config unless ``restart`` (which discards it), and
    ``FileExistsError`` if ``out_dir`` is already complete unless ``overwrite`` (replaced only once the new run is
    complete). ``progress`` is called once per finished seed with {"done", "total", "kept", "task", "seed",
    "success", "resumed"} (done and kept count the seeds of earlier runs too). ``record`` runs one seed (a
    module-level function, so worker processes can import it); tests pass a fake.
    """
    out = Path(out_dir)
    work = WorkDir(out)
    if out.exists() and not overwrite:
        raise FileExistsError(f"{out} exists; pass overwrite=True to replace it")
    tasks = config.task_list()
    out.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    cpu0 = _cpu_s()
    load0 = os.getloadavg()[0]
    with work.session(config.to_dict(), restart=restart):
        slots = [_Slot(t, p, n, math.ceil(n * config.max_tries_per_episode) + 2, first=config.seed_offset)
                 for t in tasks for p in PARTITIONS if (n := config.episodes.get(p, 0)) > 0]
        by_key = {(s.task, s.partition): s for s in slots}
        resumed = 0
        for (task, seed), failure in work.finished().items():
            slot = by_key.get((task, partition_of(seed)))
            offset = seed - SEED_RANGES[partition_of(seed)].start - config.seed_offset
            if slot is not None and 0 <= offset < slot.max_tries:
                slot.done[offset] = failure is None
                slot.resumed.add(offset)
                if failure is not None:
                    slot.failures[offset] = failure
                resumed += 1
        run = _run_jobs(config, slots, work, workers, progress, record, resumed)
        gen_s = time.perf_counter() - t0
        cpu_s = _cpu_s() - cpu0  # this process + its finished workers (the pool is shut down by now)
        remove_stale_partials(out)
        staging = partial_dir(out)
        staging.mkdir(parents=True)
        try:
            manifest, frames = _write_partitions(config, tasks, slots, work, staging)
            wall_s = time.perf_counter() - t0
            kept = sum(len(s.kept()) for s in slots)
            sizes = {p: dataset_bytes(staging / p) for p in PARTITIONS if (staging / p).exists()}
            data_b = sum(s["data"] for s in sizes.values())
            video_b = sum(s["videos"] for s in sizes.values())
            meta_b = sum(s["meta"] for s in sizes.values())
            rec_n = run["episodes"]
            kept_resumed = sum(1 for s in slots for seed in s.kept() if seed - s.seed(0) in s.resumed)
            manifest["figures"] = {
                "workers": workers, "episodes_kept": kept,
                # this call only: an interrupted run's earlier calls recorded the rest
                "episodes_recorded": rec_n, "episodes_resumed": kept_resumed,
                "seeds_tried": sum(len(s.tried()) for s in slots), "seeds_run": run["seeds"],
                "frames": frames, "frames_recorded": run["frames"], "wall_s": round(wall_s, 2),
                "record_s": round(gen_s, 2), "write_s": round(wall_s - gen_s, 2),
                "worker_episode_s_sum": round(run["seconds"], 2),
                "worker_stage_cpu_s_sum": {k: round(v, 2) for k, v in run["stages"].items()},
                "worker_stage_cpu_s_per_episode": {k: round(v / max(rec_n, 1), 3) for k, v in run["stages"].items()},
                "episodes_per_min": round(rec_n / wall_s * 60, 2) if wall_s > 0 else None,
                "frames_per_s": round(run["frames"] / wall_s, 1) if wall_s > 0 else None,
                # CPU time says what the work costs whatever else runs on the machine: episodes per CPU-minute,
                # and what that makes on all of this machine's cores if nothing else ran
                "record_cpu_s": round(cpu_s, 2),
                "cpu_s_per_episode": round(cpu_s / rec_n, 2) if rec_n else None,
                "episodes_per_min_if_cores_free": round(60 * rec_n / cpu_s * min(workers, os.cpu_count() or 1), 1)
                if rec_n and cpu_s > 0 else None,
                "camera_every": config.camera_every,
                "bytes": {"data": data_b, "videos": video_b, "meta": meta_b},
                "bytes_per_episode": {"data": data_b // max(kept, 1), "videos": video_b // max(kept, 1),
                                      "data_plus_videos": (data_b + video_b) // max(kept, 1)},
                "bytes_per_frame_data_plus_videos": round((data_b + video_b) / max(frames, 1), 1),
                # other processes on the machine slow recording down; the 1-min load average says how busy it was
                "load_avg_1m": {"start": round(load0, 2), "end": round(os.getloadavg()[0], 2),
                                "cpus": os.cpu_count()},
            }
            (staging / MANIFEST).write_text(json.dumps(manifest, indent=2) + "\n")
            move_into_place(staging, out, overwrite)
        except BaseException:
            shutil.rmtree(staging, ignore_errors=True)
            raise
    work.remove()
    return manifest


def _cpu_s() -> float:
    """User + system CPU seconds of this process and of its children that have ended."""
    import resource

    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def _run_jobs(config, slots, work: WorkDir, workers, progress, record, resumed: int) -> dict:
    """Run seeds until every slot has its episodes or has used up its tries, committing each finished seed to
    ``work``. Returns what this call recorded: {"episodes", "seeds", "frames", "seconds", "stages"}."""
    stats = {"episodes": 0, "seeds": 0, "frames": 0, "seconds": 0.0, "stages": {}}

    def next_job(slot: _Slot) -> tuple[int, RecordJob] | None:
        o = slot.next_offset()
        if o is None:
            return None
        slot.pending.add(o)
        seed = slot.seed(o)
        return o, RecordJob(slot.task, seed, slot.partition,
                            config.joint_std if config.noisy(slot.partition, seed) else 0.0,
                            str(work.tmp_dir(slot.task, seed)), config.camera_sizes, config.video,
                            config.camera_every, **config.fault_shifts(slot.task, slot.partition, seed))

    def finish(slot: _Slot, offset: int, r: dict) -> None:
        job = r["job"]
        record_info = {"steps": r["steps"], "seconds": round(r.get("seconds", 0.0), 3),
                       "joint_std": job.joint_std, "grasp_shift": job.grasp_shift, "hover_shift": job.hover_shift,
                       "grasp_faults": r.get("grasp_faults", 0), "hover_faults": r.get("hover_faults", 0),
                       "stages": r.get("stages")}
        if r["success"]:
            work.commit_success(r["encoded"], Path(job.shard_dir), record_info)
            stats["episodes"] += 1
            stats["frames"] += r["encoded"].episode.length
        else:
            failure = r["failure"] or f"no success within {r['steps']} steps"
            work.commit_failure(job.task, job.seed, failure, record_info)
            shutil.rmtree(job.shard_dir, ignore_errors=True)
            slot.failures[offset] = failure
        slot.pending.discard(offset)
        slot.done[offset] = bool(r["success"])
        stats["seeds"] += 1
        stats["seconds"] += r.get("seconds", 0.0)
        for k, v in (r.get("stages") or {}).items():
            stats["stages"][k] = stats["stages"].get(k, 0.0) + v
        if progress is not None:
            done = sum(len(s.done) for s in slots)
            todo = 0
            for s in slots:  # seeds still needed at least, if every one of them succeeds
                if s.next_offset() is not None:
                    todo += max(s.wanted - sum(s.done.values()) - len(s.pending), 0)
            progress({"done": done, "total": done + sum(len(s.pending) for s in slots) + todo,
                      "kept": sum(len(s.kept()) for s in slots), "task": job.task, "seed": job.seed,
                      "success": r["success"], "resumed": resumed})

    if workers <= 1:
        for slot in slots:
            while (nj := next_job(slot)) is not None:
                finish(slot, nj[0], record(nj[1]))
        return stats

    pool = ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn"), initializer=die_with_parent)
    try:
        running = {}

        def top_up(slot: _Slot) -> None:
            while (nj := next_job(slot)) is not None:
                running[pool.submit(record, nj[1])] = (slot, nj[0])

        for slot in slots:  # all wanted seeds up front, task by task; top-ups follow as failures come back
            top_up(slot)
        while running:
            finished, _ = wait(running, return_when=FIRST_COMPLETED)
            for fut in finished:
                slot, offset = running.pop(fut)
                finish(slot, offset, fut.result())
                top_up(slot)
    except KeyboardInterrupt:
        # Ctrl-C: stop now. Every finished seed is committed already; the episodes in flight are lost (their
        # temporary directories are removed on the next start), and the workers would otherwise run on.
        for proc in list((getattr(pool, "_processes", None) or {}).values()):
            proc.terminate()
        raise
    finally:
        # On an error, drop the queued seeds and wait only for the ones running.
        pool.shutdown(wait=True, cancel_futures=True)
    return stats


def _write_partitions(config: GenerateConfig, tasks: list[str], slots: list[_Slot], work: WorkDir,
                      staging: Path) -> tuple[dict, int]:
    """Write each partition's kept episodes from ``work`` into ``staging``; returns (manifest, frames)."""
    by_part = {p: [s for s in slots if s.partition == p] for p in PARTITIONS}
    check_disjoint({p: [seed for s in ss for seed in s.kept()] for p, ss in by_part.items()})
    parts = {}
    frames = 0
    for p in PARTITIONS:
        order = sorted((tasks.index(s.task), seed, s.task) for s in by_part[p] for seed in s.kept())
        ids = []
        if order:
            with DatasetWriter(staging / p, fps=FPS, atomic=False) as w:
                for _, seed, task in order:
                    enc, _ = work.load(task, seed)
                    w.add_encoded(enc)
                    ids.append(enc.episode.episode_id)
                    frames += enc.episode.length
        r = SEED_RANGES[p]
        parts[p] = {
            "dataset": p if order else None,
            "seed_range": [r.start, r.stop],  # [start, stop)
            "episode_ids": ids,
            "counts": {s.task: len(s.kept()) for s in by_part[p]},
            "wanted_per_task": config.episodes.get(p, 0),
            "seeds": {s.task: s.kept() for s in by_part[p]},
            "noisy_seeds": {s.task: [x for x in s.kept() if config.noisy(p, x)] for s in by_part[p]},
            **{f"{kind}_fault_seeds": {s.task: [x for x in s.kept() if config.fault(s.task, p, x) == kind]
                                       for s in by_part[p]} for kind in ("grasp", "hover")},
            "failed_seeds": {s.task: {str(s.seed(o)): s.failures[o] for o in s.tried() if not s.done[o]}
                             for s in by_part[p] if any(not s.done[o] for o in s.tried())},
            "shortfall": {s.task: s.wanted - len(s.kept()) for s in by_part[p] if len(s.kept()) < s.wanted},
        }
    manifest = {"config": config.to_dict(), "tasks": tasks, "partitions": parts,
                "seed_rule": "partition = the range holding the seed (backend.library.partitions.partition_of)",
                "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    return manifest, frames


def read_manifest(out_dir: str | Path) -> dict:
    return json.loads((Path(out_dir) / MANIFEST).read_text())


__all__ = ["GenerateConfig", "MANIFEST", "RecordJob", "episode_id", "generate", "read_manifest", "record_episode"]

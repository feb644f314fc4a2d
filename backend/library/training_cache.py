"""A training cache: the frames a model reads (10 Hz, the chunk rate), decoded once from a generated dataset's mp4s
into memory-mapped numpy arrays, so a training epoch never decodes video.

    summary = build_cache("data/episodes/full", TrainingCacheConfig(partitions=("policy_train",)))
    cache = TrainingCache.open("data/episodes/full_cache/policy_train")
    img = cache.images["overhead"][i]                  # (H, W, 3) uint8, a view into the memory map
    ep, t = cache.row_episode[i], cache.row_frame[i]   # which episode, which 50 Hz frame
    chunk = codec.chunk(cache.episode_actions(ep), t)  # the k-step label chunk exactly as the micro-demos cut it

One directory per partition (``<out>/<partition>/``), built in a hidden sibling and renamed into place whole:

    index.json              format/version, source dataset, every, cameras, per-episode metadata (id, task, seed,
                            instruction, subtask spans, its rows and 50 Hz frames), the array files, build time
    images.<camera>.npy     (N, H, W, 3) uint8: frame t = 0, every, 2·every, … of each episode, episodes back to back
    row_episode.npy         (N,) int32   index into index.json "episodes"
    row_frame.npy           (N,) int32   the row's frame in its episode (50 Hz)
    row_subtask.npy         (N,) int16   the subtask span holding that frame (index into the episode's spans; -1 none)
    row_task.npy            (N,) int16   index into index.json "tasks"
    proprio.npy             (N, 14) float32 at the row's frame
    actions.npy             (N, 14) float32 the expert label at the row's frame
    actions_50hz.npy        (F, 14) float32 every frame's label (chunks sample it every r frames, clamped at the end)
    executed_50hz.npy       (F, 14) float32 what the robot was sent
    gripper_pos_50hz.npy    (F, 2, 3) float32 both grippers [m], robot base frame (micro-demo waypoints)

Only frames whose cameras were refreshed are cached: ``every`` must be a multiple of each episode's
``camera_every`` (generated episodes render their cameras every 5th frame), so a cached image is never a held one.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Callable

import numpy as np

from backend.library.partitions import LIBRARY, POLICY_TRAIN, RETRIEVER_TRAIN, VALIDATION
from backend.library.atomic_dir import move_into_place, partial_dir, remove_stale_partials
from backend.library.lerobot import camera_of, is_dataset, list_episodes, read_episode, read_info
from backend.library.worker_process import die_with_parent

FORMAT = "icivla.training_cache"
VERSION = 1
INDEX = "index.json"


class CacheError(ValueError):
    """A cache directory that is missing, of another format or version, or inconsistent with its index."""


@dataclass
class TrainingCacheConfig:
    """Args:
    every: cache frames 0, every, 2·every, … of each 50 Hz episode. 5 = 10 Hz, the text-action chunk rate: a
        chunk sampled from a cached row lands on cached rows.
    partitions: which partitions of a generated directory. Evaluation is left out by default: closed-loop
        evaluation runs its own seeds and nothing trains on them.
    cameras: camera keys to cache; empty = every camera of the dataset.
    sizes: camera → (width, height) [px] to resize to (area filter); cameras not listed keep their size. The three
        default cameras take ~99 kB a row at full size (~11 MB per 560-frame episode at 10 Hz).
    workers: processes decoding episodes in parallel (each fills its own rows of the memory maps).
    max_episodes: cache only the first N episodes of each partition (in episode-index order); None: all of them.
        For a consumer that needs a sample, not the partition (the planner's gate tuning).
    """

    every: int = 5
    partitions: tuple[str, ...] = (POLICY_TRAIN, RETRIEVER_TRAIN, LIBRARY, VALIDATION)
    cameras: tuple[str, ...] = ()
    sizes: dict[str, tuple[int, int]] = field(default_factory=dict)
    workers: int = 1
    max_episodes: int | None = None

    def __post_init__(self):
        from backend.library.partitions import PARTITIONS

        if self.every < 1:
            raise ValueError(f"every must be >= 1, got {self.every}")
        if not self.partitions or set(self.partitions) - set(PARTITIONS):
            raise ValueError(f"partitions must be a non-empty subset of {PARTITIONS}, got {self.partitions}")
        for cam, (w, h) in self.sizes.items():
            if not (8 <= w <= 2048 and 8 <= h <= 2048):
                raise ValueError(f"size of {cam!r} {(w, h)} out of range 8..2048 px")
        if self.workers < 1:
            raise ValueError(f"workers must be >= 1, got {self.workers}")
        if self.max_episodes is not None and self.max_episodes < 1:
            raise ValueError(f"max_episodes must be >= 1 or None, got {self.max_episodes}")


def _rows_of(length: int, every: int) -> int:
    return math.ceil(length / every)


def _npy(path: Path, shape: tuple, dtype) -> np.memmap:
    return np.lib.format.open_memmap(path, mode="w+", dtype=dtype, shape=shape)


# --- building ---------------------------------------------------------------------------------------------------


def _fill(job: dict) -> None:
    """Decode ``job["episodes"]`` of a dataset and write their rows into the memory maps under ``job["root"]``."""
    import cv2

    root = Path(job["root"])
    arrays = {name: np.load(root / f"{name}.npy", mmap_mode="r+") for name in job["arrays"]}
    every = job["every"]
    for e in job["episodes"]:
        ep = read_episode(job["src"], e["episode_index"], images=True, meta=e["meta"])
        if every % ep.camera_every:
            raise CacheError(f"{ep.episode_id}: its cameras refresh every {ep.camera_every} frames; caching every "
                             f"{every} frames would cache held images (use a multiple of {ep.camera_every})")
        r0, r1 = e["rows"]
        f0, f1 = e["frames"]
        t = np.arange(0, ep.length, every)
        for cam, (h, w, _) in job["cameras"].items():
            frames = ep.images[cam][t]
            if frames.shape[1:3] != (h, w):
                frames = np.stack([cv2.resize(f, (w, h), interpolation=cv2.INTER_AREA) for f in frames])
            arrays[f"images.{cam}"][r0:r1] = frames
        sub = np.full(ep.length, -1, np.int16)
        for i, s in enumerate(ep.subtasks):
            sub[max(s.start, 0): min(s.end, ep.length)] = i
        arrays["row_episode"][r0:r1] = e["index"]
        arrays["row_frame"][r0:r1] = t
        arrays["row_subtask"][r0:r1] = sub[t]
        arrays["row_task"][r0:r1] = e["task_index"]
        arrays["proprio"][r0:r1] = ep.proprio[t]
        arrays["actions"][r0:r1] = ep.actions[t]
        arrays["actions_50hz"][f0:f1] = ep.actions
        arrays["executed_50hz"][f0:f1] = ep.actions if ep.executed is None else ep.executed
        arrays["gripper_pos_50hz"][f0:f1] = ep.gripper_pos
    for a in arrays.values():
        a.flush()


def build_partition_cache(dataset_dir: str | Path, out_dir: str | Path, config: TrainingCacheConfig = None,
                          overwrite: bool = False, progress: Callable[[int, int], None] | None = None) -> dict:
    """Cache one LeRobot v3 dataset (a partition of a generated directory) at ``out_dir``; returns its summary."""
    config = config or TrainingCacheConfig()
    src, out = Path(dataset_dir), Path(out_dir)
    if not is_dataset(src):
        raise FileNotFoundError(f"{src} is not a LeRobot v3 dataset (no meta/info.json)")
    if out.exists() and not overwrite:
        raise FileExistsError(f"{out} exists; pass overwrite=True to rebuild it")
    t0 = time.perf_counter()
    info = read_info(src)
    all_metas = list_episodes(src)
    metas = all_metas[: config.max_episodes]
    src_cams = {camera_of(k): tuple(f["shape"]) for k, f in info["features"].items() if f["dtype"] == "video"}
    unknown = set(config.cameras) - set(src_cams)
    if unknown:
        raise ValueError(f"cameras {sorted(unknown)} not in {src} (it has {sorted(src_cams)})")
    cams = {c: src_cams[c] for c in (config.cameras or tuple(src_cams))}
    cams = {c: ((config.sizes[c][1], config.sizes[c][0], 3) if c in config.sizes else s) for c, s in cams.items()}

    tasks: list[str] = []
    episodes, jobs_eps = [], []
    rows = frames = 0
    for i, m in enumerate(metas):
        n = _rows_of(m["length"], config.every)
        task = m.get("task_family") or m["tasks"][0]
        if task not in tasks:
            tasks.append(task)
        episodes.append({
            "episode_id": m.get("episode_id"), "task": task, "seed": m.get("seed"), "instruction": m["tasks"][0],
            "source": m.get("source"), "length": m["length"], "camera_every": int(m.get("camera_every") or 1),
            "rows": [rows, rows + n], "frames": [frames, frames + m["length"]],
            "subtasks": [{"name": a, "instruction": b, "start": int(s), "end": int(e)} for a, b, s, e in zip(
                m.get("subtask_names") or [], m.get("subtask_instructions") or [],
                m.get("subtask_start_frames") or [], m.get("subtask_end_frames") or [])],
        })
        jobs_eps.append({"index": i, "episode_index": m["episode_index"], "meta": m, "task_index": tasks.index(task),
                         "rows": [rows, rows + n], "frames": [frames, frames + m["length"]]})
        rows += n
        frames += m["length"]
    if rows == 0:
        raise ValueError(f"{src} holds no frames")
    dim = info["features"]["action"]["shape"][0]
    specs = {f"images.{c}": ((rows, *s), np.uint8) for c, s in cams.items()}
    specs.update({
        "row_episode": ((rows,), np.int32), "row_frame": ((rows,), np.int32), "row_subtask": ((rows,), np.int16),
        "row_task": ((rows,), np.int16), "proprio": ((rows, dim), np.float32), "actions": ((rows, dim), np.float32),
        "actions_50hz": ((frames, dim), np.float32), "executed_50hz": ((frames, dim), np.float32),
        "gripper_pos_50hz": ((frames, 2, 3), np.float32),
    })

    out.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_partials(out)
    staging = partial_dir(out)
    staging.mkdir()
    try:
        for name, (shape, dtype) in specs.items():
            _npy(staging / f"{name}.npy", shape, dtype).flush()  # header + sparse file; _fill writes the rows
        batch = max(1, min(8, len(jobs_eps) // (4 * config.workers)))  # episodes per job (maps opened per job)
        jobs = [{"root": str(staging), "src": str(src), "arrays": list(specs), "every": config.every,
                 "cameras": cams, "episodes": jobs_eps[i: i + batch]} for i in range(0, len(jobs_eps), batch)]
        done = 0
        if config.workers > 1 and len(jobs) > 1:
            with ProcessPoolExecutor(config.workers, mp_context=get_context("spawn"),
                                     initializer=die_with_parent) as pool:
                for job, _ in zip(jobs, pool.map(_fill, jobs)):
                    done += len(job["episodes"])
                    if progress:
                        progress(done, len(metas))
        else:
            for job in jobs:
                _fill(job)
                done += len(job["episodes"])
                if progress:
                    progress(done, len(metas))
        nbytes = sum(p.stat().st_size for p in staging.iterdir())
        index = {
            "format": FORMAT, "version": VERSION, "source": str(src.resolve()), "fps": info["fps"],
            "every": config.every, "rate_hz": info["fps"] / config.every, "rows": rows, "frames_50hz": frames,
            "cameras": {c: list(s) for c, s in cams.items()}, "source_cameras": {c: list(s) for c, s in
                                                                                src_cams.items()},
            "tasks": tasks, "episodes": episodes, "max_episodes": config.max_episodes,
            "source_episodes": len(all_metas),
            "arrays": {n: {"file": f"{n}.npy", "shape": list(s), "dtype": np.dtype(d).name}
                       for n, (s, d) in specs.items()},
            "bytes": nbytes, "build_s": round(time.perf_counter() - t0, 2),
        }
        (staging / INDEX).write_text(json.dumps(index, indent=1))
        move_into_place(staging, out, overwrite)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return {"out": str(out), "episodes": len(episodes), "rows": rows, "frames_50hz": frames, "bytes": nbytes,
            "build_s": index["build_s"], "cameras": index["cameras"]}


def default_cache_dir(src: str | Path) -> Path:
    """``<src>_cache`` beside a generated directory (``data/episodes/full`` → ``data/episodes/full_cache``)."""
    src = Path(src)
    return src.parent / f"{src.name}_cache"


def build_cache(src: str | Path, config: TrainingCacheConfig = None, out: str | Path | None = None,
                overwrite: bool = False, progress: Callable[[str, int, int], None] | None = None) -> dict:
    """Cache the partitions of a generated directory (``data generate``'s output, or one LeRobot v3 dataset) under
    ``out`` (default ``default_cache_dir(src)``), one sub-directory per partition. Returns a summary per partition
    and the totals."""
    config = config or TrainingCacheConfig()
    src = Path(src)
    out = Path(out) if out is not None else default_cache_dir(src)
    if is_dataset(src):
        targets = {src.name: src}
    else:
        targets = {p: src / p for p in config.partitions}
        missing = [p for p, d in targets.items() if not is_dataset(d)]
        if missing:
            raise FileNotFoundError(f"{src} has no dataset for partitions {missing} (generated with "
                                    f"`icivla data generate`?)")
    t0 = time.perf_counter()
    load0 = os.getloadavg()[0]
    parts = {}
    for name, d in targets.items():
        cb = (lambda i, n, name=name: progress(name, i, n)) if progress else None
        parts[name] = build_partition_cache(d, out / name, config, overwrite=overwrite, progress=cb)
    n_ep, rows = sum(p["episodes"] for p in parts.values()), sum(p["rows"] for p in parts.values())
    nbytes, build_s = sum(p["bytes"] for p in parts.values()), round(time.perf_counter() - t0, 2)
    return {"src": str(src), "out": str(out), "every": config.every, "partitions": parts, "episodes": n_ep,
            "rows": rows, "bytes": nbytes, "build_s": build_s, "build_s_per_episode": round(build_s / n_ep, 3),
            "bytes_per_row": nbytes // max(rows, 1), "workers": config.workers,
            # the machine may be shared: the 1-min load average before and after
            "load_avg_1m": {"start": round(load0, 2), "end": round(os.getloadavg()[0], 2), "cpus": os.cpu_count()}}


# --- reading ----------------------------------------------------------------------------------------------------


class TrainingCache:
    """One cached partition, its arrays memory-mapped read-only (nothing is read until indexed).

    Attributes: ``index`` (index.json), ``episodes`` (its per-episode list), ``tasks``, ``images`` (camera →
    (N, H, W, 3) uint8), ``row_episode``, ``row_frame``, ``row_subtask``, ``row_task``, ``proprio``, ``actions``,
    ``actions_50hz``, ``executed_50hz``, ``gripper_pos_50hz``.
    """

    def __init__(self, root: Path, index: dict, arrays: dict[str, np.ndarray]):
        self.root, self.index = root, index
        self.episodes, self.tasks = index["episodes"], index["tasks"]
        self.every = index["every"]
        self.images = {n.removeprefix("images."): a for n, a in arrays.items() if n.startswith("images.")}
        for n, a in arrays.items():
            if not n.startswith("images."):
                setattr(self, n, a)

    @classmethod
    def open(cls, path: str | Path) -> "TrainingCache":
        root = Path(path)
        if not (root / INDEX).is_file():
            raise CacheError(f"{root} is not a training cache (no {INDEX}; build one with `icivla data cache`)")
        index = json.loads((root / INDEX).read_text())
        if index.get("format") != FORMAT or index.get("version") != VERSION:
            raise CacheError(f"{root}: format {index.get('format')!r} version {index.get('version')!r}, "
                             f"this code reads {FORMAT!r} version {VERSION}; rebuild it")
        arrays = {}
        for name, spec in index["arrays"].items():
            a = np.load(root / spec["file"], mmap_mode="r")
            if list(a.shape) != spec["shape"] or a.dtype.name != spec["dtype"]:
                raise CacheError(f"{root / spec['file']}: {a.shape} {a.dtype}, index says {spec['shape']} "
                                 f"{spec['dtype']}")
            arrays[name] = a
        return cls(root, index, arrays)

    def __len__(self) -> int:
        return self.index["rows"]

    def episode_rows(self, i: int) -> slice:
        a, b = self.episodes[i]["rows"]
        return slice(a, b)

    def episode_actions(self, i: int) -> np.ndarray:
        """(T, 14) labels of episode ``i`` at 50 Hz (for ``TextActionCodec.chunk(actions, frame)``)."""
        a, b = self.episodes[i]["frames"]
        return self.actions_50hz[a:b]

    def episode_gripper_pos(self, i: int) -> np.ndarray:
        a, b = self.episodes[i]["frames"]
        return self.gripper_pos_50hz[a:b]

    def row_of(self, episode: int, frame: int) -> int:
        """The row holding ``frame`` of ``episode``; a frame between cached ones raises KeyError."""
        if frame % self.every or not 0 <= frame < self.episodes[episode]["length"]:
            raise KeyError(f"frame {frame} of episode {episode} is not cached (every {self.every} frames)")
        return self.episodes[episode]["rows"][0] + frame // self.every


__all__ = ["CacheError", "TrainingCache", "TrainingCacheConfig", "build_cache", "build_partition_cache",
           "default_cache_dir"]

"""Building a ``WindowCache`` from a generated partition in bounded memory: the episodes in parts decoded by several
processes, each part saved, the parts joined on disk in episode order; the parts survive a kill.

    cache = episodes_cache(episodes_dir, "policy_train", data_dir, cfg, workers=2, out=dest)  # memory-mapped result
    join_saved([part_a, part_b], dest)                                                     # concat, on disk
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
from pathlib import Path

import numpy as np

from models.policy.configuration_policy import PolicyConfig
from models.policy.data import WindowCache, demos_from_episodes


def _cache_part(args) -> str:
    episodes_dir, partition, data_dir, stride, cfg_dict, meta, lo, hi, out, done = args
    cfg = PolicyConfig.from_dict(cfg_dict)
    cache = WindowCache.from_demos(demos_from_episodes(episodes_dir, partition, data_dir, stride, slice(lo, hi),
                                                       on_episode=lambda: done.put(1)), cfg, meta)
    return str(cache.save(out))


PART_EPISODES = 150  # episodes per part of a split cache build: ~0.3 GB of windows, ~1 GB peak in its process


def episodes_cache(episodes_dir, partition: str, data_dir, cfg: PolicyConfig, meta: dict | None = None,
                   stride: int | None = None, workers: int = 1, progress: bool = False, out=None,
                   part_episodes: int = PART_EPISODES) -> WindowCache:
    """``WindowCache.from_demos(demos_from_episodes(...))``, in bounded memory: the episodes are cut into contiguous
    parts of ``part_episodes``, decoded by ``workers`` processes (video decoding and resizing are most of the time),
    each part saved to disk, and the parts joined on disk in episode order (``join_saved``): the same windows in the
    same order as one process would make. ``out``: where the joined cache is written (the result is memory-mapped
    from there; the parts wait beside it, so a build killed midway decodes only the missing parts when run again);
    without it the result is in memory. A partition of up to ``part_episodes`` episodes with one worker
    is built in memory directly. ``progress``: a bar over episodes."""
    import tempfile
    from concurrent.futures import ProcessPoolExecutor
    from multiprocessing import get_context

    from backend.library.worker_process import die_with_parent

    from tqdm import tqdm

    from backend.library.lerobot.reader import list_episodes

    if part_episodes < 1:
        raise ValueError(f"part_episodes must be >= 1, got {part_episodes}")
    n = len(list_episodes(Path(episodes_dir) / partition))
    bar = tqdm(total=n, desc=f"cache {partition}", unit="ep", disable=not progress)
    if workers <= 1 and n <= part_episodes:
        cache = WindowCache.from_demos(demos_from_episodes(episodes_dir, partition, data_dir, stride,
                                                           on_episode=lambda: bar.update(1)), cfg, meta)
        bar.close()
        return cache if out is None else WindowCache.load(cache.save(out))
    n_parts = max(min(workers, n), -(-n // part_episodes))
    bounds = np.linspace(0, n, n_parts + 1).astype(int)
    ctx = get_context("spawn")
    with contextlib.ExitStack() as stack:
        if out is None:
            parts_dir = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="icivla-cache-")))
        else:  # kept across a kill: a rerun decodes only the parts not yet saved
            parts_dir = Path(out).with_name(f".{Path(out).name}.parts-{n_parts}")
            parts_dir.mkdir(parents=True, exist_ok=True)
        manager = stack.enter_context(ctx.Manager())
        done = manager.Queue()  # one item per episode a worker has cut: the progress bar's feed
        parts, jobs = [], []
        for i, (lo, hi) in enumerate(zip(bounds[:-1], bounds[1:])):
            part = parts_dir / f"part{i:04d}"
            parts.append(part)
            if (part / "meta.json").is_file():  # saved by an earlier, interrupted build
                bar.update(int(hi - lo))
            elif hi > lo:
                jobs.append((str(episodes_dir), partition, str(data_dir), stride, cfg.to_dict(), meta, int(lo),
                             int(hi), str(part), done))
        if jobs:
            with ProcessPoolExecutor(max(1, min(workers, len(jobs))), mp_context=ctx,
                                     initializer=die_with_parent) as pool:
                futures = [pool.submit(_cache_part, j) for j in jobs]
                while not all(f.done() for f in futures):
                    _drain(done, bar, timeout=0.5)
                _drain(done, bar, timeout=0.0)
                for f in futures:
                    f.result()  # a worker's error surfaces here
        bar.close()
        parts = [p for p in parts if (p / "meta.json").is_file()]
        if out is None:
            return WindowCache.concat([WindowCache.load(p, mmap=False) for p in parts])
        joined = WindowCache.load(join_saved(parts, out))
        shutil.rmtree(parts_dir)
        return joined


def join_saved(parts, out) -> Path:
    """Join saved caches into one at ``out`` (written beside it and renamed into place, as ``save``) without holding
    them in memory: each column is a preallocated memory-mapped .npy filled part by part. The result equals
    ``WindowCache.concat`` of the loaded parts, saved."""
    caches = [WindowCache.load(p) for p in parts]
    if not caches:
        raise ValueError("nothing to join")
    out = Path(out)
    tmp = out.with_name(f".{out.name}.tmp-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    n = sum(len(c) for c in caches)

    def column(fname: str, cols: list) -> None:
        ref = next((c for c in cols if c is not None), None)
        if ref is None:  # an optional column no part has
            return
        dst = np.lib.format.open_memmap(tmp / f"{fname}.npy", mode="w+", dtype=ref.dtype, shape=(n,) + ref.shape[1:])
        i = 0
        for c, cache in zip(cols, caches):
            m = len(cache)
            if c is None:  # as concat: a part without an optional column contributes NaN rows
                dst[i:i + m] = np.nan
            else:
                for j in range(0, m, 2048):
                    dst[i + j:i + min(m, j + 2048)] = c[j:j + 2048]
            i += m
        dst.flush()
        del dst

    for name in ("subtask_index", "phase", "proprio", "actions", "last_action", "goal"):
        column(name, [getattr(c, name) for c in caches])
    for cam in caches[0].images:
        column(f"img_{cam}", [c.images[cam] for c in caches])
    text = {k: [x for c in caches for x in c.text[k]] for k in caches[0].text}
    (tmp / "meta.json").write_text(json.dumps({"text": text, "meta": dict(caches[0].meta), "n": n}) + "\n")
    if out.exists():
        shutil.rmtree(out)
    tmp.rename(out)
    return out


def _drain(q, bar, timeout: float) -> None:
    """Move the finished-episode ticks waiting in ``q`` onto ``bar`` (waiting up to ``timeout`` for the first)."""
    import queue

    try:
        bar.update(q.get(timeout=timeout) if timeout else q.get_nowait())
        while True:
            bar.update(q.get_nowait())
    except queue.Empty:
        pass


__all__ = ["PART_EPISODES", "episodes_cache", "join_saved"]

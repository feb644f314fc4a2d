"""The adaptation experiment's demonstrations: which library-partition seeds to demonstrate, recording them (scripted
expert, or a scripted operator through the Teleoperate panel's session), and adding them to and removing them from
the library so that it is left as found — even after a kill.

    seeds = demo_seeds("SortCubesSwapped", n=5)        # library-partition seeds covering the variant's texts
    with DemoJournal(data_dir).lock():
        journal.recover(lib)                           # a killed run's demos out again
        journal.begin(task); add ...; evaluate ...; journal.remove(lib, task); journal.end()

The journal (``<data dir>/adapt/journal.json``, written atomically) names the variant whose demos are in the library
from before the first add until after the last delete. Every add and delete is one atomic library commit; on a rerun
``recover`` deletes every episode of a journalled task, so the library holds exactly the episodes it held before
(the experiment refuses to start on a library that already holds episodes of a variant: its "without" cell would
not be without them).
"""

from __future__ import annotations

import fcntl
import json
import os
from contextlib import contextmanager
from pathlib import Path

from backend.library.partitions import LIBRARY, partition_seeds

ADAPT_DIR = "adapt"
JOURNAL = "journal.json"
DEMO_SEED_OFFSET = 90_000  # into the library partition's range: far from the default library's first seeds
CANDIDATES = 200  # seeds scanned for coverage


class AdaptationError(RuntimeError):
    """The experiment cannot run or went wrong (the message says what to do)."""


def demo_seeds(task: str, n: int, offset: int = DEMO_SEED_OFFSET) -> list[int]:
    """``n`` library-partition seeds whose episodes together show every global instruction and every subtask
    instruction ``task`` writes (as far as ``n`` allows): greedily the next seed that adds an unseen text, then the
    following seeds. A demonstrator shows each variation of a new task once; the planner and the retriever match
    instructions exactly first."""
    from sim import EnvConfig, make_env

    env = make_env(task, EnvConfig(render=False))
    try:
        seen: set[str] = set()
        chosen: list[int] = []
        rest: list[int] = []
        for seed in partition_seeds(LIBRARY, CANDIDATES, offset):
            if len(chosen) >= n:
                break
            env.reset(seed=seed)
            texts = {env.instruction, *(s.instruction for s in env.episode.subtasks)}
            if texts - seen:
                chosen.append(seed)
                seen |= texts
            else:
                rest.append(seed)
        return sorted(chosen + rest[: n - len(chosen)])
    finally:
        env.close()


def record_expert_demo(task: str, seed: int, env_config=None):
    """The scripted expert's episode of ``task`` at ``seed`` as a library ``EpisodeData`` (cameras at 10 Hz, as
    generated episodes); raises AdaptationError when the expert fails."""
    from dataclasses import replace

    from backend.library.generate import episode_id
    from backend.library.schema import EpisodeData
    from sim import EnvConfig, make_env
    from sim.experts.runner import run_expert

    env = make_env(task, replace(env_config or EnvConfig(), render=False))  # only the 10 Hz frames are rendered
    try:
        rec = run_expert(env, seed, record_images=True, camera_every=5)
    finally:
        env.close()
    if not rec.success:
        raise AdaptationError(f"the {task} expert failed on seed {seed}: {rec.failure or 'time limit'}")
    return EpisodeData.from_record(rec, episode_id(task, seed), LIBRARY)


def episode_ids(lib, task: str | None = None) -> list[str]:
    """Every committed episode id of ``lib`` (of ``task``), sorted."""
    out, offset = [], 0
    while True:
        rows, total = lib.list_episodes(task=task, offset=offset, limit=500)
        out += [r["episode_id"] for r in rows]
        offset += len(rows)
        if not rows or offset >= total:
            return sorted(out)


class DemoJournal:
    """Args:
    data_dir: the library's data dir (the journal and its lock live in ``<data dir>/adapt/``).
    """

    def __init__(self, data_dir):
        self.dir = Path(data_dir) / ADAPT_DIR
        self.path = self.dir / JOURNAL

    @contextmanager
    def lock(self):
        """Hold ``<data dir>/adapt/lock`` (one experiment per library; released when the process dies)."""
        self.dir.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.dir / "lock", os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise AdaptationError(f"another `icivla eval adapt` is using this library (it holds {self.dir}/lock)")
        try:
            yield self
        finally:
            os.close(fd)

    def pending(self) -> dict | None:
        """What a killed run left: {"task": …} whose demos may still be in the library (None: nothing)."""
        if not self.path.is_file():
            return None
        try:
            return json.loads(self.path.read_text())
        except (OSError, ValueError):
            return {"task": None, "torn": True}

    def recover(self, lib, tasks) -> list[str]:
        """Delete what a killed run left (the journalled task's episodes; a torn journal: every one of ``tasks``)
        and drop the journal. Returns the deleted episode ids."""
        left = self.pending()
        if left is None:
            return []
        deleted = []
        for task in ([left["task"]] if left.get("task") else list(tasks)):
            deleted += self.remove(lib, task)
        self.end()
        return deleted

    def begin(self, task: str, note: dict | None = None) -> None:
        """Before the first add of ``task``'s demos."""
        self.dir.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(f".{JOURNAL}.{os.getpid()}.tmp")
        tmp.write_text(json.dumps({"task": task, **(note or {})}) + "\n")
        os.replace(tmp, self.path)

    @staticmethod
    def remove(lib, task: str) -> list[str]:
        """Delete every episode of ``task`` from ``lib`` (each delete one atomic commit)."""
        ids = episode_ids(lib, task)
        for eid in ids:
            lib.delete_episode(eid)
        return ids

    def end(self) -> None:
        """After the last delete."""
        self.path.unlink(missing_ok=True)


__all__ = ["ADAPT_DIR", "AdaptationError", "DEMO_SEED_OFFSET", "DemoJournal", "demo_seeds", "episode_ids",
           "record_expert_demo"]

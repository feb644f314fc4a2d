"""The retriever's data: micro-demos of a partition, with the offline-only fields (waypoints, episode, phase) that
mining and evaluation need laid out as arrays.

    demos = partition_demos("data/episodes/full", "retriever_train", data_dir="data")   # cut with the library's stats
    ds = DemoSet(demos)                  # ds.waypoints (N, k, 2, 3), ds.episode / ds.task / ds.subtask codes, ds.phase

Anchors and candidates of training come from ``retriever_train`` only, queries of evaluation from ``validation``,
and the items ranked are the library's own (``Library.demos()``); no other partition is read. Micro-demos of the
generated partitions are cut exactly as the library cuts its own (``default_to_microdemos`` of the library's data
dir: the training split's statistics and workspace bounds).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

TRAIN_PARTITION, QUERY_PARTITION = "retriever_train", "validation"


def partition_demos(episodes_dir: str | Path, partition: str, data_dir: str | Path, progress=None) -> list:
    """Every micro-demo of one generated partition (a LeRobot v3 dataset under ``episodes_dir/partition``)."""
    from backend.library.default_builder import default_to_microdemos
    from backend.library.lerobot import iter_episodes, list_episodes

    if partition not in (TRAIN_PARTITION, QUERY_PARTITION):
        raise ValueError(f"the retriever reads only {TRAIN_PARTITION} (training) and {QUERY_PARTITION} (queries), "
                         f"not {partition!r}")
    part = Path(episodes_dir) / partition
    if not (part / "meta" / "info.json").is_file():
        raise FileNotFoundError(f"no {partition} dataset under {episodes_dir} (run `icivla data generate`)")
    cut = default_to_microdemos(data_dir)
    n = len(list_episodes(part))
    out = []
    for i, ep in enumerate(iter_episodes(part, images=True)):
        out += cut(ep)
        if progress:
            progress(i + 1, n)
    return out


def _codes(values: list[str]) -> tuple[np.ndarray, list[str]]:
    names = sorted(set(values))
    where = {v: i for i, v in enumerate(names)}
    return np.array([where[v] for v in values], np.int64), names


class DemoSet:
    """Micro-demos plus array views of their labels. Waypoints are offline supervision only: the encoder never
    sees them (``features.FeatureTable`` reads instructions, images and proprio)."""

    def __init__(self, demos: list, vocab: "DemoSet | None" = None):
        self.demos = list(demos)
        self.ids = [d.demo_id for d in self.demos]
        self.episode, self.episodes = _codes([d.episode_id for d in self.demos])
        tasks = [d.task for d in self.demos]
        subtasks = [d.subtask_name for d in self.demos]
        if vocab is None:
            self.task, self.tasks = _codes(tasks)
            self.subtask, self.subtasks = _codes(subtasks)
        else:  # share another set's codes, so subtask 3 means the same thing in both (-1: unknown to it)
            self.tasks, self.subtasks = vocab.tasks, vocab.subtasks
            self.task = np.array([vocab.tasks.index(t) if t in vocab.tasks else -1 for t in tasks], np.int64)
            self.subtask = np.array([vocab.subtasks.index(s) if s in vocab.subtasks else -1 for s in subtasks],
                                    np.int64)
        self.phase = np.array([d.phase for d in self.demos], np.float64)
        self.waypoints = (np.stack([np.asarray(d.waypoints, np.float64) for d in self.demos]) if self.demos
                          else np.zeros((0, 1, 2, 3)))

    def __len__(self) -> int:
        return len(self.phase)

    @classmethod
    def pair(cls, a: list, b: list) -> tuple["DemoSet", "DemoSet"]:
        """Two sets with shared task/subtask codes (e.g. validation queries and library items)."""
        both = cls(list(a) + list(b))
        return cls(a, vocab=both), cls(b, vocab=both)


__all__ = ["DemoSet", "QUERY_PARTITION", "TRAIN_PARTITION", "partition_demos"]

"""The detector's data: frames of segmented episodes (a training cache, ``backend/library/training_cache.py``) paired
with a subtask instruction and whether that subtask is complete at the frame.

    data = CompletionData.from_caches([TrainingCache.open(p) for p in paths], config)
    data.samples            # (S,) rows into data.images / data.proprio
    data.instructions[i], data.labels[i]

A frame in span s gives three samples, the questions the tracker asks while it is on subtask j:
    j = s      "is the subtask under way complete?"               no  (0)
    j = s - 1  "is the previous one complete?" (a tracker late)   yes (1)
    j = s + 1  "is the next one complete?" (a tracker early)      no  (0)
A frame after the last span (the episode went on after success) says the last subtask is complete. The labels come
from the episodes' subtask spans (the segmenter's, or the sim's at recording time); the detector itself only ever
sees images, proprio and the instruction.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from models.planner.configuration_detector import DetectorConfig
from models.planner.detector import resize_images


@dataclass
class CompletionData:
    """Args:
    images: camera → (R, h, w, 3) uint8 at the config's sizes (every row of every cache, back to back).
    proprio: (R, 14) float32.
    row_episode: (R,) index into ``episodes``; row_frame: (R,) the row's 50 Hz frame in its episode.
    episodes: per episode {"episode_id", "task", "instruction", "subtasks": [{name, instruction, start, end}],
        "rows": [a, b) into the rows above, "length"}.
    samples / instructions / labels: (S,) the training samples (row, subtask instruction, 0/1).
    """

    images: dict[str, np.ndarray]
    proprio: np.ndarray
    row_episode: np.ndarray
    row_frame: np.ndarray
    episodes: list[dict]
    samples: np.ndarray
    instructions: list[str]
    labels: np.ndarray

    @classmethod
    def from_caches(cls, caches: list, config: DetectorConfig, progress=None) -> "CompletionData":
        """Rows of training caches (``TrainingCache``: 10 Hz frames of a generated partition)."""
        parts = []
        for k, cache in enumerate(caches):
            missing = [c for c in config.cameras if c not in cache.images]
            if missing:
                raise ValueError(f"{cache.root}: the cache has no cameras {missing} (has {sorted(cache.images)})")
            eps = [{**{x: e[x] for x in ("episode_id", "task", "instruction", "length")},
                    "subtasks": e["subtasks"], "rows": list(e["rows"])} for e in cache.episodes]
            parts.append(({c: resize_images(np.asarray(cache.images[c]), config.image_sizes[c])
                           for c in config.cameras}, np.asarray(cache.proprio, np.float32),
                          np.asarray(cache.row_episode, np.int64), np.asarray(cache.row_frame, np.int64), eps))
            if progress:
                progress(k + 1, len(caches))
        return cls._build(parts, config)

    @classmethod
    def from_episodes(cls, episodes: list, config: DetectorConfig, every: int = 5) -> "CompletionData":
        """Frames 0, every, 2·every, … of in-memory ``EpisodeData`` (a library episode, a test's recording)."""
        parts = []
        for i, ep in enumerate(episodes):
            t = np.arange(0, ep.length, every)
            spans = [{"name": s.name, "instruction": s.instruction, "start": int(s.start), "end": int(s.end)}
                     for s in ep.subtasks]
            meta = {"episode_id": ep.episode_id, "task": ep.task, "instruction": ep.instruction,
                    "length": int(ep.length), "subtasks": spans, "rows": [0, len(t)]}
            parts.append(({c: resize_images(np.asarray(ep.images[c])[t], config.image_sizes[c])
                           for c in config.cameras}, np.asarray(ep.proprio, np.float32)[t],
                          np.zeros(len(t), np.int64), t.astype(np.int64), [meta]))
        return cls._build(parts, config)

    @classmethod
    def _build(cls, parts: list, config: DetectorConfig) -> "CompletionData":
        """Concatenate (images, proprio, row_episode, row_frame, episodes) parts and make the samples."""
        images: dict[str, list] = {c: [] for c in config.cameras}
        proprio, row_ep, row_frame, episodes = [], [], [], []
        samples, instructions, labels = [], [], []
        r0 = 0
        for imgs, prop, rep, rfr, eps in parts:
            for c in config.cameras:
                images[c].append(imgs[c])
            proprio.append(prop)
            row_frame.append(rfr)
            row_ep.append(rep + len(episodes))
            for e in eps:
                a, b = e["rows"]
                spans = sorted(e["subtasks"], key=lambda s: s["start"])
                episodes.append({**e, "subtasks": spans, "rows": [a + r0, b + r0]})
                for r in range(a, b):
                    for j, y in _questions(spans, int(rfr[r])):
                        samples.append(r + r0), instructions.append(spans[j]["instruction"]), labels.append(y)
            r0 += len(prop)
        if not samples:
            raise ValueError("no segmented frames (episodes without subtask spans?)")
        return cls({c: np.concatenate(v) for c, v in images.items()}, np.concatenate(proprio),
                   np.concatenate(row_ep), np.concatenate(row_frame), episodes, np.asarray(samples, np.int64),
                   instructions, np.asarray(labels, np.float32))

    def __len__(self) -> int:
        return len(self.samples)

    def proprio_stats(self) -> tuple[np.ndarray, np.ndarray]:
        return self.proprio.mean(0), self.proprio.std(0)

    def batch(self, idx: np.ndarray, rng: np.random.Generator | None = None, shift_px: int = 0):
        """(images camera → (B, h, w, 3) uint8, proprio (B, 14), instructions, labels (B,)) of samples ``idx``;
        with ``rng`` each image is shifted by up to ``shift_px`` pixels (edge padding)."""
        rows = self.samples[idx]
        imgs = {c: v[rows] for c, v in self.images.items()}
        if rng is not None and shift_px > 0:
            imgs = {c: _shift(v, rng, shift_px) for c, v in imgs.items()}
        return imgs, self.proprio[rows], [self.instructions[i] for i in idx], self.labels[idx]


def _questions(spans: list[dict], frame: int) -> list[tuple[int, int]]:
    """(subtask j, complete?) samples of one frame (see the module docstring)."""
    s = next((i for i, sp in enumerate(spans) if sp["start"] <= frame < sp["end"]), None)
    if s is None:
        return [(len(spans) - 1, 1)] if spans and frame >= spans[-1]["end"] else []
    return [(j, y) for j, y in ((s, 0), (s - 1, 1), (s + 1, 0)) if 0 <= j < len(spans)]


def _shift(frames: np.ndarray, rng: np.random.Generator, px: int) -> np.ndarray:
    n, h, w, _ = frames.shape
    padded = np.pad(frames, ((0, 0), (px, px), (px, px), (0, 0)), mode="edge")
    dy, dx = rng.integers(0, 2 * px + 1, size=(2, n))
    return np.stack([padded[i, dy[i]:dy[i] + h, dx[i]:dx[i] + w] for i in range(n)])


__all__ = ["CompletionData"]

"""The Save step: the operator's labels applied to the proposed spans, and the recording added to the library as
one ``EpisodeData`` with its micro-demos (one atomic ``Library.add_episode``; no retraining)."""

from __future__ import annotations

import time
import uuid
from typing import Callable

from backend.library.schema import SubtaskSpan
from backend.runtime.teleop.buffer import RecordingBuffer
from backend.runtime.teleop.errors import TeleopError
from backend.runtime.teleop.snapshot import SaveResult


def relabel(spans: list[SubtaskSpan], labels: list[str] | dict[int, str] | None) -> list[SubtaskSpan]:
    """``spans`` with the operator's instructions: ``labels`` per span in order, or {span index: label}; an empty
    or missing label keeps the proposed instruction. More labels than spans is a ``TeleopError``."""
    if isinstance(labels, dict):
        labels = [labels.get(i) for i in range(len(spans))]
    labels = list(labels or [])
    if len(labels) > len(spans):
        raise TeleopError(f"{len(labels)} labels for {len(spans)} subtasks")
    labels += [None] * (len(spans) - len(labels))
    return [SubtaskSpan(s.name, (lab or "").strip() or s.instruction, s.start, s.end)
            for s, lab in zip(spans, labels)]


def save_recording(rec: RecordingBuffer, spans: list[SubtaskSpan], labels, library: Callable,
                   to_microdemos: Callable | None = None) -> tuple[SaveResult, int]:
    """Add ``rec`` with ``spans`` relabelled by ``labels`` to ``library()`` (opened only once the episode is
    built). Returns the ``SaveResult`` and the library's episode count after the add."""
    edited = relabel(spans, labels)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    ep = rec.episode(f"teleop-{rec.task}-{stamp}-{uuid.uuid4().hex[:6]}", edited)
    lib = library()
    res = lib.add_episode(ep, to_microdemos=to_microdemos)
    demos, episodes = lib.counts()
    return SaveResult(res.episode_id, ep.length, res.n_demos, demos), episodes


__all__ = ["relabel", "save_recording"]

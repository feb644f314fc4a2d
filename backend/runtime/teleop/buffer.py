"""RecordingBuffer: the frames of one teleop recording, its ``.rrd`` file, and what Stop makes of them.

Frame t is the observation before action t (camera images, proprio, gripper positions) and action t. The buffer
turns into an ``EpisodeData(source="teleop", partition="library")`` (``episode``) and, at Stop, into the
segmenter's proposed ``SubtaskSpan``s over the task's subtask templates (``propose``). Alongside, each frame is
logged to a ``backend.runtime.recording.RunRecorder`` (``open_recorder``), whose failures never stop the demonstration.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Callable

import numpy as np

from backend.library.partitions import LIBRARY
from backend.library.schema import TELEOP, EpisodeData, SubtaskSpan
from backend.runtime.recording import RunRecorder

log = logging.getLogger(__name__)


def open_recorder(directory: Path, env, seed: int) -> RunRecorder | None:
    """A ``<directory>/<time>_teleop_<task>_seed<seed>.rrd`` recorder with ``env``'s episode logged (None: it could
    not start; logged, since a recording problem must not stop the demonstration)."""
    try:
        rec = RunRecorder.create(directory, TELEOP, env.task.name, seed)
        rec.log_episode(env.instruction, [s.instruction for s in env.episode.subtasks], task=env.task.name,
                        seed=seed, source=TELEOP)
        return rec
    except Exception:
        log.exception("teleop session: could not start a recording in %s", directory)
        return None


class RecordingBuffer:
    """Frames of one recording (frame t: the observation before action t).

    Args:
        templates: the task's subtasks as [(name, instruction), …], in order (the segmenter's templates).
        recorder: the ``.rrd`` writer (None: no file); dropped if logging to it fails.
    """

    def __init__(self, task: str, seed: int, instruction: str, templates: list[tuple[str, str]],
                 recorder: RunRecorder | None):
        self.task, self.seed, self.instruction, self.templates = task, seed, instruction, templates
        self.recorder = recorder
        self.images: dict[str, list[np.ndarray]] = {}
        self.proprio: list[np.ndarray] = []
        self.gripper_pos: list[np.ndarray] = []
        self.actions: list[np.ndarray] = []
        self.success = False

    @classmethod
    def for_env(cls, env, seed: int, recorder: RunRecorder | None) -> "RecordingBuffer":
        """An empty buffer for ``env``'s current task and episode."""
        templates = [(s.name, s.instruction) for s in env.episode.subtasks]
        return cls(env.task.name, seed, env.instruction, templates, recorder)

    def __len__(self) -> int:
        return len(self.actions)

    def add(self, obs, action: np.ndarray, info: Callable[[], dict]) -> None:
        """Append frame ``len(self)`` and log it to the ``.rrd`` (``info()``: the env's info, read only for that)."""
        t = len(self)
        for k, img in obs.images.items():
            self.images.setdefault(k, []).append(img)
        self.proprio.append(np.asarray(obs.proprio, np.float32))
        self.gripper_pos.append(np.asarray(obs.gripper_pos, np.float32))
        self.actions.append(np.asarray(action, np.float32))
        if self.recorder is not None:
            try:
                i = info()
                self.recorder.log_step(t, images=obs.images, proprio=obs.proprio, target=action,
                                       gripper_pos=obs.gripper_pos, subtask_index=i["subtask_index"],
                                       subtask=i["subtask_instruction"])
            except Exception:
                log.exception("teleop session: recording to %s failed; continuing without it", self.recorder.path)
                self.abort()

    def abort(self) -> None:
        """Drop the ``.rrd`` (nothing is left on disk)."""
        if self.recorder is not None:
            self.recorder.abort()
            self.recorder = None

    def finish(self, outcome: str) -> Path | None:
        """Close the ``.rrd`` with ``outcome`` ("success" if the task succeeded); its path (None: no file, or it
        could not be finished; logged)."""
        if self.recorder is None:
            return None
        try:
            return self.recorder.close("success" if self.success else outcome)
        except Exception:
            log.exception("teleop session: could not finish the recording %s", self.recorder.path)
            return None

    def propose(self) -> list[SubtaskSpan]:
        """The segmenter's spans (tiling the frames, in template order) for the operator to label."""
        from backend.library.segmenter import segment

        return segment(self.episode("proposal", [], images=False), self.templates)

    def episode(self, episode_id: str, spans: list[SubtaskSpan], images: bool = True) -> EpisodeData:
        """The recording as an episode (``images=False``: without camera frames, e.g. for the segmenter)."""
        return EpisodeData(
            episode_id=episode_id, task=self.task, source=TELEOP, partition=LIBRARY, instruction=self.instruction,
            subtasks=spans, actions=np.stack(self.actions), proprio=np.stack(self.proprio),
            gripper_pos=np.stack(self.gripper_pos),
            images={k: np.stack(v) for k, v in self.images.items()} if images else {},
            seed=self.seed, success=self.success,
        )


__all__ = ["RecordingBuffer", "open_recorder"]

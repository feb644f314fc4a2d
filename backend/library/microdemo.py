"""Micro-demonstrations (the paper's E): fixed-horizon windows cut from each subtask of an episode.

    builder = MicroDemoBuilder(MicroDemoConfig(), stats, bounds)    # stats: NormStats, bounds: WorkspaceBounds
    demos = builder.from_episode(ep)                                # list[MicroDemo], subtask by subtask

Inside a subtask [start, end) a window starts every ``stride`` frames: start, start + stride, … < end, so a subtask
of n frames yields ceil(n / stride) windows. A window at frame s carries the k-step action chunk sampled every r
frames (s, s + r, …, s + (k − 1) r; past the episode end the last action repeats, as in the codec), its text, the
proprio at s, both grippers' k waypoints — where the grippers are after each step of the chunk, frames
s + r, …, s + k r (clamped to the last frame), normalised by the workspace bounds — the images at s as JPEG, and
its phase (s − start) / (end − start − 1) ∈ [0, 1] within the subtask. A window may run past its subtask into
the next one: that is the motion that follows. In an episode whose cameras ran slower than the control rate
(``EpisodeData.camera_every``) the starts move up to the frames that hold a fresh image.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from backend.library.images import encode_jpeg
from backend.library.schema import EpisodeData, MicroDemo, SubtaskSpan
from models.normalization import NormStats, WorkspaceBounds
from models.text_actions import TextActionCodec, TextActionConfig
from sim.constants import CAMERA_KEYS


@dataclass
class MicroDemoConfig:
    """Args:
    stride: frames between window starts inside a subtask. 10 (0.2 s) gives ~4 overlapping windows over any frame
        with the default 0.8 s chunk: phase-dense enough for retrieval, ~45 demos per 450-frame episode.
    text: the text-action settings (k, chunk rate, bins) shared with the policy's codec.
    cameras: image keys kept (main camera first, then the wrists); keys an episode lacks are skipped.
    jpeg_quality: 0..100 for the stored JPEGs.
    """

    stride: int = 10
    text: TextActionConfig = field(default_factory=TextActionConfig)
    cameras: tuple[str, ...] = CAMERA_KEYS
    jpeg_quality: int = 85

    def __post_init__(self):
        if self.stride < 1:
            raise ValueError(f"stride must be ≥ 1, got {self.stride}")
        if not 1 <= self.jpeg_quality <= 100:
            raise ValueError(f"jpeg_quality must be in 1..100, got {self.jpeg_quality}")

    @property
    def k(self) -> int:
        return self.text.chunk_len

    @property
    def rate(self) -> int:
        return self.text.chunk_rate


def window_starts(span: SubtaskSpan, stride: int, camera_every: int = 1) -> list[int]:
    """Frames where windows start inside ``span``: ceil((end − start) / stride) of them.

    In an episode whose cameras refresh every ``camera_every`` frames each start moves up to the next refreshed frame
    (a multiple of ``camera_every``), so a window's images, proprio and actions come from the same instant; starts
    that fall together are kept once, and a span too short to hold a refreshed frame keeps its first frame.
    """
    starts = range(span.start, span.end, stride)
    if camera_every == 1:
        return list(starts)
    moved = sorted({s for s in (-(-x // camera_every) * camera_every for x in starts) if s < span.end})
    return moved or [span.start]


class MicroDemoBuilder:
    """Cuts episodes into ``MicroDemo``s with the training split's action statistics and workspace bounds."""

    def __init__(self, config: MicroDemoConfig, stats: NormStats, bounds: WorkspaceBounds):
        self.config = config
        self.codec = TextActionCodec(config.text, stats)
        self.bounds = bounds

    def waypoint_frames(self, start: int, length: int) -> np.ndarray:
        """Frames after each step of a chunk from ``start``: start + r, …, start + k r, clamped to the last."""
        c = self.config
        return np.minimum(start + c.rate * np.arange(1, c.k + 1), length - 1)

    def window(self, ep: EpisodeData, index: int, span: SubtaskSpan, start: int) -> MicroDemo:
        actions = self.codec.chunk(ep.actions, start).astype(np.float32)  # (k, 14)
        waypoints = self.bounds.normalize(ep.gripper_pos[self.waypoint_frames(start, ep.length)])  # (k, 2, 3)
        images = {cam: encode_jpeg(ep.images[cam][start], self.config.jpeg_quality)
                  for cam in self.config.cameras if cam in ep.images}
        return MicroDemo(
            demo_id=f"{ep.episode_id}/{index}/{start}", episode_id=ep.episode_id, task=ep.task,
            partition=ep.partition, source=ep.source, global_instruction=ep.instruction, subtask_name=span.name,
            subtask_instruction=span.instruction, subtask_index=index, start=start,
            phase=float((start - span.start) / max(span.end - span.start - 1, 1)),
            proprio=np.asarray(ep.proprio[start], np.float32), actions=actions,
            action_text=self.codec.encode_actions(actions), waypoints=waypoints, images=images,
        )

    def from_episode(self, ep: EpisodeData, subtasks: list[SubtaskSpan] | None = None) -> list[MicroDemo]:
        """Windows of every subtask of ``ep`` (or of ``subtasks``, e.g. the segmenter's spans)."""
        spans = ep.subtasks if subtasks is None else subtasks
        out = []
        for i, span in enumerate(spans):
            if not 0 <= span.start < span.end <= ep.length:
                raise ValueError(f"subtask {span.name!r} [{span.start}, {span.end}) outside 0..{ep.length}")
            out += [self.window(ep, i, span, s) for s in window_starts(span, self.config.stride, ep.camera_every)]
        return out


__all__ = ["MicroDemoBuilder", "MicroDemoConfig", "window_starts"]

"""In-memory records that flow through the library: a recorded episode and its micro-demonstrations.

Keys of arrays are spelled once here; files on disk (LeRobot v3, LanceDB) are written from and read back into these.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from backend.library.partitions import PARTITIONS
from sim.constants import CONTROL_HZ

EXPERT, TELEOP = SOURCES = ("expert", "teleop")  # who produced an episode
FPS = CONTROL_HZ  # frame rate of recorded episodes = control rate of the simulation


@dataclass
class SubtaskSpan:
    name: str
    instruction: str
    start: int  # first frame (inclusive)
    end: int  # last frame (exclusive)


@dataclass
class EpisodeData:
    """One recorded episode. Frame t holds the observation before action t.

    Args:
        episode_id: unique, stable ("SingleArmGrasp-expert-000123" or a teleop uuid).
        actions: (T, 14) expert/operator labels; executed: (T, 14) what the robot was sent (labels + noise).
        proprio: (T, 14); gripper_pos: (T, 2, 3) [m] robot base frame (left, right).
        images: camera key → (T, H, W, 3) uint8.
        camera_every: the cameras refreshed every this many frames: frame t shows the image rendered at
            t - t % camera_every (1: every frame is its own; generated episodes use 5, i.e. 10 Hz, the chunk rate).
    """

    episode_id: str
    task: str
    source: str
    partition: str
    instruction: str
    subtasks: list[SubtaskSpan]
    actions: np.ndarray
    proprio: np.ndarray
    gripper_pos: np.ndarray
    images: dict[str, np.ndarray]
    executed: np.ndarray | None = None
    seed: int | None = None
    success: bool = True
    fps: int = FPS
    camera_every: int = 1

    def __post_init__(self):
        if self.camera_every < 1:
            raise ValueError(f"camera_every must be >= 1, got {self.camera_every}")
        if self.partition not in PARTITIONS:
            raise ValueError(f"partition must be one of {PARTITIONS}, got {self.partition!r}")
        if self.source not in SOURCES:
            raise ValueError(f"source must be one of {SOURCES}, got {self.source!r}")
        t = len(self.actions)
        for name, arr in [("proprio", self.proprio), ("gripper_pos", self.gripper_pos), *self.images.items()]:
            if len(arr) != t:
                raise ValueError(f"{name} has {len(arr)} frames, actions have {t}")

    @property
    def length(self) -> int:
        return len(self.actions)

    @classmethod
    def from_record(cls, rec, episode_id: str, partition: str, source: str = EXPERT) -> "EpisodeData":
        """From ``sim.experts.runner.EpisodeRecord`` (recorded with ``record_images=True``)."""
        spans = [SubtaskSpan(s["name"], s["instruction"], s["start"], s["end"]) for s in rec.subtasks
                 if s["start"] is not None]
        return cls(
            episode_id=episode_id, task=rec.task, source=source, partition=partition, instruction=rec.instruction,
            subtasks=spans, actions=np.asarray(rec.actions, np.float32), proprio=np.asarray(rec.proprio, np.float32),
            gripper_pos=np.asarray(rec.gripper_pos, np.float32),
            images={k: np.stack(v) for k, v in rec.images.items()},
            executed=np.asarray(rec.executed, np.float32), seed=rec.seed, success=rec.success,
            camera_every=getattr(rec, "camera_every", 1),
        )


@dataclass
class MicroDemo:
    """E = ⟨global instruction, subtask instruction, main + wrist images at the window start, proprio, k-step action
    chunk as text, both grippers' k 3D waypoints normalised by the training-split workspace bounds⟩."""

    demo_id: str  # f"{episode_id}/{subtask_index}/{start}"
    episode_id: str
    task: str
    partition: str
    source: str
    global_instruction: str
    subtask_name: str
    subtask_instruction: str
    subtask_index: int
    start: int  # frame of the window start in the episode
    phase: float  # position of the window within its subtask, 0 (start) .. 1 (end)
    proprio: np.ndarray  # (14,)
    actions: np.ndarray  # (k, 14) raw chunk (sampled at the chunk rate)
    action_text: str
    waypoints: np.ndarray  # (k, 2, 3) normalised to [0, 1] per axis
    images: dict[str, bytes] = field(default_factory=dict)  # camera key → JPEG bytes at the window start

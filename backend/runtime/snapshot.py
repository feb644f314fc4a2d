"""Snapshot: an immutable view of a session's latest state, handed to the UI and the API (any thread may read it)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Snapshot:
    """What every session publishes: its env's scene, cameras and subtask progress.

    Args:
        session: the publishing session's name ("expert", "teleop", ...).
        status: "idle" (no env yet), "loading", "ready" (reset, not running), "running", "done", "stopped", "error"
            (a session may add its own, e.g. teleop's "teleop").
        model_id: changes whenever a new env (hence a new MjModel) was built, unique across the process's sessions;
            ``model`` is that model (read geometry only).
        episode_id: changes at every reset; ``geom_rgba`` holds the colours drawn at that reset.
        frame: changes at every published state (reset or tick).
        subtasks: the episode's subtask instructions, in order; ``subtask_index`` == len(subtasks) once all are done.
        ticks_per_s: control steps per second over the last second of ticking.
        body_pos / body_quat: data.xpos (nbody, 3) and data.xquat (nbody, 4, wxyz), world frame.
    """

    session: str = ""
    status: str = "idle"
    task: str | None = None
    seed: int | None = None
    model_id: int = 0
    model: object | None = None
    episode_id: int = 0
    frame: int = 0
    step: int = 0
    max_steps: int = 0
    instruction: str = ""
    subtasks: tuple[str, ...] = ()
    subtask_index: int = 0
    success: bool = False
    failure: str | None = None
    error: str | None = None
    ticks_per_s: float = 0.0
    images: dict[str, np.ndarray] = field(default_factory=dict)
    body_pos: np.ndarray | None = None
    body_quat: np.ndarray | None = None
    geom_rgba: np.ndarray | None = None

    @property
    def subtask_instruction(self) -> str | None:
        i = self.subtask_index
        return self.subtasks[i] if i < len(self.subtasks) else None

    @property
    def active(self) -> bool:
        return self.status in ("loading", "running")


__all__ = ["Snapshot"]

"""Task = objects + randomised reset + an *ordered* list of subtasks, each with an instruction and a success predicate.

A task succeeds only when its subtasks complete in order. A subtask whose predicate turns true (from false) before
its turn is an order violation and fails the episode — LIBERO checks goals as a conjunction; we enforce the order.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field
from typing import Any, Callable

import mujoco
import numpy as np

from sim.state import SceneState

Predicate = Callable[[SceneState], bool]


@dataclass(frozen=True)
class Subtask:
    name: str  # stable identifier, e.g. "open_drawer"
    instruction: str  # fine-grained instruction, e.g. "open the drawer with the right gripper"
    done: Predicate
    hold_steps: int = 3  # the predicate must hold this many consecutive control steps


@dataclass
class Episode:
    """What a reset drew: the global instruction, the ordered subtasks and the parameters the expert needs."""

    instruction: str
    subtasks: list[Subtask]
    params: dict[str, Any] = field(default_factory=dict)


class Task(abc.ABC):
    """One task family. Subclasses define objects, reset and subtasks; see ``sim/tasks/*.py``."""

    name: str = ""
    max_steps: int = 400
    description: str = ""

    def __init__(self, config: dict | None = None):
        """``config`` overrides entries of ``default_config()`` (randomisation ranges); unknown keys are an error."""
        defaults = self.default_config()
        unknown = sorted(set(config or {}) - set(defaults))
        if unknown:
            raise ValueError(f"{self.name}: unknown config keys {unknown}; known: {sorted(defaults)}")
        self.config = {**defaults, **(config or {})}

    @staticmethod
    def default_config() -> dict:
        return {}

    @abc.abstractmethod
    def add_objects(self, spec: mujoco.MjSpec) -> None:
        """Add this task's bodies to the scene spec."""

    @abc.abstractmethod
    def reset(self, rng: np.random.Generator, state: SceneState) -> Episode:
        """Place the objects at random (write ``state.data.qpos``) and return the episode drawn."""

    # --- helpers for subclasses ----------------------------------------------------------------------------------
    @staticmethod
    def set_free_pose(state: SceneState, joint: str, pos, yaw: float = 0.0) -> None:
        m, d = state.model, state.data
        adr = m.jnt_qposadr[m.joint(joint).id]
        d.qpos[adr : adr + 3] = pos
        d.qpos[adr + 3 : adr + 7] = [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]
        vadr = m.jnt_dofadr[m.joint(joint).id]
        d.qvel[vadr : vadr + 6] = 0.0

    @staticmethod
    def pick(rng: np.random.Generator, options):
        return options[int(rng.integers(len(options)))]


class Progress:
    """Tracks ordered subtask completion for one episode."""

    def __init__(self, subtasks: list[Subtask], state: SceneState):
        self.subtasks = subtasks
        self.index = 0  # the current subtask
        self.completed_at: list[int] = []  # control step at which each subtask completed
        self.failure: str | None = None
        self._streak = 0
        self._was_true = [s.done(state) for s in subtasks]

    @property
    def success(self) -> bool:
        return self.failure is None and self.index == len(self.subtasks)

    @property
    def done(self) -> bool:
        return self.success or self.failure is not None

    @property
    def current(self) -> Subtask | None:
        return self.subtasks[self.index] if self.index < len(self.subtasks) else None

    def update(self, state: SceneState, step: int) -> None:
        if self.done:
            return
        now = [s.done(state) for s in self.subtasks]
        for j in range(self.index + 1, len(self.subtasks)):
            if now[j] and not self._was_true[j]:
                self.failure = (
                    f"subtask {self.subtasks[j].name!r} completed before {self.subtasks[self.index].name!r}"
                )
                return
        self._was_true = now
        if now[self.index]:
            self._streak += 1
            if self._streak >= self.subtasks[self.index].hold_steps:
                self.completed_at.append(step)
                self.index += 1
                self._streak = 0
        else:
            self._streak = 0

"""Which subtask the robot is on: ``SubtaskTracker`` (the interface) and ``OracleTracker`` (the simulator's own
subtask predicates).

    tracker = OracleTracker()
    tracker.reset(instruction, subtask_instructions)        # a new episode
    state = tracker.update(observation, info)               # every control step
    state.index, state.instruction, state.changed, tracker.oracle

The oracle reads ``info`` (the env's subtask progress): it knows exactly when a subtask is done, which a deployed
robot does not. Every result of a rollout that uses it says ``oracle_subtask: true``. ``VisualTracker``
(``visual_tracker.py``) implements the same interface from the observation alone (``oracle = False``);
``make_tracker(rollout_config)`` gives the one a ``RolloutConfig.tracker`` names.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass


@dataclass(frozen=True)
class SubtaskState:
    """Args:
    index: the current subtask (== n once all are done).
    instruction: its instruction ("" once all are done).
    changed: the index differs from the previous update's (True at the first update after a reset).
    steps_in_subtask: control steps since the current subtask began (by this tracker's account).
    """

    index: int
    instruction: str
    changed: bool
    steps_in_subtask: int


class SubtaskTracker(abc.ABC):
    oracle: bool = False  # reads simulator state (recorded in every result)
    name: str = "tracker"

    def reset(self, instruction: str, subtasks: list[str]) -> None:
        """A new episode with the global ``instruction`` and its ordered subtask instructions."""
        self.instruction, self.subtasks = instruction, list(subtasks)
        self._index: int | None = None
        self._since = 0

    @abc.abstractmethod
    def current_index(self, observation: dict, info: dict) -> int:
        """The current subtask's index from this step's observation (and, for an oracle, ``info``)."""

    def update(self, observation: dict, info: dict) -> SubtaskState:
        i = int(self.current_index(observation, info))
        changed = i != self._index
        self._since = 0 if changed else self._since + 1
        self._index = i
        text = self.subtasks[i] if i < len(self.subtasks) else ""
        return SubtaskState(i, text, changed, self._since)


class OracleTracker(SubtaskTracker):
    """The simulator's ordered subtask predicates (``info["subtask_index"]``)."""

    oracle = True
    name = "oracle"

    def current_index(self, observation: dict, info: dict) -> int:
        return int(info["subtask_index"])


def make_tracker(config) -> SubtaskTracker:
    """The tracker a ``RolloutConfig`` names: "oracle" or "visual" (its detector loaded here, torch with it)."""
    if config.tracker == "visual":
        from backend.runtime.rollout.visual_tracker import VisualTracker

        from models.planner.configuration_detector import GateConfig

        gate = GateConfig(**config.gate) if config.gate else None
        return VisualTracker.from_checkpoint(config.tracker_checkpoint, gate)
    if config.tracker != "oracle":
        raise ValueError(f"unknown tracker {config.tracker!r}")
    return OracleTracker()


__all__ = ["OracleTracker", "SubtaskState", "SubtaskTracker", "make_tracker"]

"""``VisualTracker``: the current subtask from what the cameras and joints show — a learned completion detector
(``models/planner``) read through a hysteresis gate — never from the simulator's state.

    tracker = VisualTracker.from_checkpoint("data/planner/detector.safetensors")   # the gate tuned at training
    tracker.reset(instruction, subtask_instructions)
    state = tracker.update(observation, info)     # ``info`` is not read
    tracker.history                               # (step, subtask, p) of every evaluation

Every ``gate.every`` control steps it asks the detector p(the current subtask is complete | images, proprio, the
subtask's instruction) and advances once p > ``threshold`` at ``consecutive`` evaluations in a row, after at least
``min_dwell`` steps in the subtask. Results of rollouts that use it say ``oracle_subtask: false``.
"""

from __future__ import annotations

from backend.runtime.rollout.tracker import SubtaskTracker
from models.planner.configuration_detector import GateConfig
from models.planner.gate import CompletionGate


class VisualTracker(SubtaskTracker):
    oracle = False
    name = "visual"

    def __init__(self, detector, gate: GateConfig | None = None):
        """``detector``: anything with ``probability(observation, subtask_instruction) -> float``
        (``models.planner.detector.CompletionDetector``)."""
        self.detector = detector
        self.gate_config = gate or GateConfig()
        self.gate = CompletionGate(self.gate_config)
        self.history: list[tuple[int, int, float]] = []
        self.advances: list[int] = []
        self.reset("", [])

    @classmethod
    def from_checkpoint(cls, path, gate: GateConfig | None = None) -> "VisualTracker":
        """The detector at ``path`` with ``gate`` (None: the gate tuned when it was trained, else the default)."""
        from models.planner.checkpoint import load_detector, read_detector_provenance

        det = load_detector(path)
        if gate is None:
            tuned = read_detector_provenance(path).get("gate")
            gate = GateConfig(**tuned) if tuned else GateConfig()
        return cls(det, gate)

    def reset(self, instruction: str, subtasks: list[str]) -> None:
        super().reset(instruction, subtasks)
        self.gate.reset()
        self._current, self._step, self._start = 0, 0, 0
        self.history, self.advances = [], []

    def current_index(self, observation: dict, info: dict) -> int:
        # a step between camera frames (RolloutConfig.frame_every; the grids coincide at 5) holds the subtask
        if (self._current < len(self.subtasks) and self._step % self.gate_config.every == 0
                and observation.get("images")):
            p = float(self.detector.probability(observation, self.subtasks[self._current]))
            self.history.append((self._step, self._current, p))
            if self.gate.update(p, self._step - self._start):
                self._current += 1
                self._start = self._step
                self.advances.append(self._step)
        self._step += 1
        return self._current


__all__ = ["VisualTracker"]

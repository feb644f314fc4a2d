"""``VisualTracker``: the current subtask from what the cameras and joints show — a learned completion detector
(``models/planner``) read through a hysteresis gate — never from the simulator's state.

    tracker = VisualTracker.from_checkpoint("data/planner/detector.safetensors")   # the gate tuned at training
    tracker.reset(instruction, subtask_instructions)
    state = tracker.update(observation, info)     # ``info`` is not read
    tracker.history                               # (step, subtask, p) of every evaluation

Every ``gate.every`` control steps it asks the detector p(the current subtask is complete | images, proprio, the
subtask's instruction) and advances once p > ``threshold`` at ``consecutive`` evaluations in a row, after at least
``min_dwell`` steps in the subtask. With ``gate.fall_back`` > 0 it also asks whether the previous subtask is
still complete and goes back to it when that probability stays below ``fall_back`` (``tracker.fallbacks``: the
steps it did). Results of rollouts that use it say ``oracle_subtask: false``.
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
        self.fallbacks: list[int] = []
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
        self._current, self._step, self._start, self._back = 0, 0, 0, 0
        self.history, self.advances, self.fallbacks = [], [], []

    def current_index(self, observation: dict, info: dict) -> int:
        # a step between camera frames (RolloutConfig.frame_every; the grids coincide at 5) holds the subtask
        if self._step % self.gate_config.every == 0 and observation.get("images"):
            advanced = False
            if self._current < len(self.subtasks):
                p = float(self.detector.probability(observation, self.subtasks[self._current]))
                self.history.append((self._step, self._current, p))
                if self.gate.update(p, self._step - self._start):
                    self._current += 1
                    self._start, self._back, advanced = self._step, 0, True
                    self.advances.append(self._step)
            if self.gate_config.fall_back and self._current > 0 and not advanced:
                self._check_previous(observation)
        self._step += 1
        return self._current

    def _check_previous(self, observation: dict) -> None:
        """Back to the previous subtask once it has visibly come undone (``GateConfig.fall_back``)."""
        g = self.gate_config
        p = float(self.detector.probability(observation, self.subtasks[self._current - 1]))
        self._back = self._back + 1 if p < g.fall_back else 0
        if self._back >= g.fall_back_consecutive and self._step - self._start >= g.min_dwell:
            self._current -= 1
            self._start, self._back = self._step, 0
            self.gate.reset()
            self.fallbacks.append(self._step)


__all__ = ["VisualTracker"]

"""Hysteresis between a completion detector and a subtask advance: p(complete) above ``threshold`` at
``consecutive`` evaluations in a row, after at least ``min_dwell`` control steps in the subtask.

    gate = CompletionGate(GateConfig())
    gate.reset()                                  # a new subtask
    if gate.update(p, steps_in_subtask): ...      # advance

``replay`` runs the same gate over a table of probabilities (evaluation on recorded episodes).
"""

from __future__ import annotations

import numpy as np

from models.planner.configuration_detector import GateConfig


class CompletionGate:
    def __init__(self, config: GateConfig | None = None):
        self.config = config or GateConfig()
        self.reset()

    def reset(self) -> None:
        self.streak = 0

    def update(self, p: float, steps_in_subtask: int) -> bool:
        """One evaluation; True: the subtask is complete (and the gate is reset for the next one)."""
        self.streak = self.streak + 1 if p > self.config.threshold else 0
        if self.streak >= self.config.consecutive and steps_in_subtask >= self.config.min_dwell:
            self.reset()
            return True
        return False


def replay(frames: np.ndarray, probs: np.ndarray, config: GateConfig) -> list[int]:
    """Advance frames of a tracker that starts on subtask 0 and, at each evaluated frame (``frames`` (R,) in
    control steps, ``config.every`` apart), reads ``probs[r, j]`` = p(subtask j complete) for its current j."""
    gate, j, start, out = CompletionGate(config), 0, int(frames[0]) if len(frames) else 0, []
    n = probs.shape[1]
    for r, t in enumerate(frames):
        if j >= n:
            break
        if gate.update(float(probs[r, j]), int(t) - start):
            out.append(int(t))
            j, start = j + 1, int(t)
    return out


__all__ = ["CompletionGate", "replay"]

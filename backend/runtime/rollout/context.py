"""Where a rollout's in-context demonstrations come from: ``ContextSource`` (the interface) and ``PhaseNNContext``
(same-subtask nearest neighbours by phase, the stand-in until the RD-Encoder retriever lands).

    source = PhaseNNContext(pool)                       # pool: a WindowCache of the library's micro-demos
    got = source.retrieve(ContextQuery(...), n=3)       # Retrieval: demos (prompt Windows), ids, scores
    policy.infer(observation, got.demos)

A ``ContextQuery`` carries only what a deployed robot observes: camera images, proprio, the operator's instruction,
the current subtask (from the ``SubtaskTracker``) and the time spent on it. An RD-Encoder source embeds the same
query and ranks the library by its similarity score.
"""

from __future__ import annotations

import abc
from collections import defaultdict
from dataclasses import dataclass, field

import numpy as np

from models.policy.instruction_match import InstructionIndex


@dataclass(frozen=True)
class ContextQuery:
    """Args:
    images: camera → (H, W, 3) uint8, the current frames.
    proprio: (14,) joint units.
    instruction / subtask_instruction: the global instruction and the tracker's current subtask.
    subtask_index: the tracker's index of that subtask.
    steps_in_subtask: control steps since the tracker entered it (50 Hz).
    step: control steps since the episode began.
    """

    images: dict
    proprio: np.ndarray
    instruction: str
    subtask_instruction: str
    subtask_index: int
    steps_in_subtask: int
    step: int


@dataclass
class Retrieval:
    """Demos for one prompt, farthest first (the closest sits right before the query), with their library ids and
    the source's similarity scores (higher = closer)."""

    demos: list
    ids: list[str]
    scores: list[float]
    info: dict = field(default_factory=dict)


class ContextSource(abc.ABC):
    name = "context"

    def reset(self) -> None:
        """A new episode."""

    @abc.abstractmethod
    def retrieve(self, query: ContextQuery, n: int) -> Retrieval:
        """``n`` demos for ``query`` (n == 0: an empty Retrieval)."""


def _start_of(demo_id: str) -> int:
    return int(demo_id.rsplit("/", 1)[1])  # MicroDemo ids are f"{episode_id}/{subtask_index}/{start}"


class PhaseNNContext(ContextSource):
    """Library windows of the query's subtask (``InstructionIndex``: by the instructions), nearest in phase to the query's estimated phase.

    The query's phase is estimated from the time it has spent in the subtask: steps_in_subtask / (L − 1), with L the
    median length [control steps] of that subtask over the library's episodes. (Offline, ``contexts.PhaseNeighbours``
    reads each validation window's true phase; a rollout knows only its clock and its tracker.)

    Args:
        pool: a ``WindowCache`` of library micro-demos at the policy's image sizes.
    """

    name = "phase-nn"

    def __init__(self, pool):
        self.pool = pool
        self.index = InstructionIndex(pool.task, pool.global_instruction, pool.subtask_instruction)
        spans: dict[tuple[str, int], list[tuple[int, float]]] = defaultdict(list)
        for i, (e, k, d) in enumerate(zip(pool.episode_id, pool.subtask_index, pool.demo_id)):
            spans[(e, int(k))].append((_start_of(d), float(pool.phase[i])))
        lengths: dict[str, list[float]] = defaultdict(list)
        inst_of = {(e, int(k)): s for e, k, s in zip(pool.episode_id, pool.subtask_index, pool.subtask_instruction)}
        for key, pts in spans.items():
            pts.sort()
            (s0, _), (s1, p1) = pts[0], pts[-1]
            if p1 > 0:
                lengths[inst_of[key]].append((s1 - s0) / p1 + 1)
        self.subtask_length = {s: float(np.median(v)) for s, v in lengths.items()}

    def candidates(self, query: ContextQuery) -> np.ndarray:
        return self.index.candidates(query.instruction, query.subtask_instruction)

    def phase(self, query: ContextQuery, candidates: np.ndarray) -> float:
        length = self.subtask_length.get(query.subtask_instruction)
        if length is None:  # a subtask matched by its words: the candidates' lengths
            lengths = [self.subtask_length[s] for s in {self.pool.subtask_instruction[i] for i in candidates}
                       if s in self.subtask_length]
            length = float(np.median(lengths)) if lengths else None
        if not length or length <= 1:
            return 0.0
        return float(min(1.0, query.steps_in_subtask / (length - 1)))

    def retrieve(self, query: ContextQuery, n: int) -> Retrieval:
        if n == 0:
            return Retrieval([], [], [])
        c = self.candidates(query)
        phase = self.phase(query, c)
        d = np.abs(self.pool.phase[c] - phase)
        order = c[np.argsort(d, kind="stable")][:n]
        while len(order) < n:  # fewer windows than asked: repeat the closest ones
            order = np.concatenate([order, order[: n - len(order)]])
        order = order[::-1]  # farthest first
        scores = (1.0 - np.abs(self.pool.phase[order] - phase)).astype(float).tolist()
        return Retrieval([self.pool.window(int(i)) for i in order], [self.pool.demo_id[int(i)] for i in order],
                         scores, {"query_phase": phase})


__all__ = ["ContextQuery", "ContextSource", "PhaseNNContext", "Retrieval"]

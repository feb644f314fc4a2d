"""Which library windows share the query's subtask, from the instructions alone (no simulator state):

    index = InstructionIndex(pool.task, pool.global_instruction, pool.subtask_instruction)
    idx = index.candidates("grab the red cube and lift it", "move the right gripper above the red cube")

1. The task: the one whose windows carry exactly this global instruction; else the task of the library instruction
   sharing the most words with it (task instructions are templates, so a new phrasing still lands in its family).
2. Within that task, windows with exactly this subtask instruction; else those whose subtask instruction shares the
   most words with it (e.g. the same motion with a cube colour the library never saw). Ties are all kept.

With ``share_subtasks`` a subtask instruction found *exactly* in the library is matched in every task that
recorded it, the query's own first: a micro-demonstration is a subtask's, wherever it was cut from. A variant
taught by five demos ("lift the red cube high") then draws its reach and grasp from the hundreds of episodes that
share those subtasks' instructions and only its new subtask from its own five. The runtime's and the
evaluations' default (``NNReplayConfig``, ``RetrieverContext``, ``EvalSpec``); the class's own default is off.
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np


def _words(text: str) -> frozenset[str]:
    return frozenset(text.lower().split())


def _jaccard(a: frozenset, b: frozenset) -> float:
    return len(a & b) / len(a | b) if a or b else 0.0


class InstructionIndex:
    def __init__(self, tasks, global_instructions, subtask_instructions, share_subtasks: bool = False):
        self.share_subtasks = bool(share_subtasks)
        self.task_of: dict[str, str] = {}
        self.groups: dict[str, dict[str, list[int]]] = defaultdict(lambda: defaultdict(list))
        for i, (t, g, s) in enumerate(zip(tasks, global_instructions, subtask_instructions)):
            self.task_of.setdefault(str(g), str(t))
            self.groups[str(t)][str(s)].append(i)
        if not self.task_of:
            raise ValueError("no windows to index")
        self._cache: dict[tuple[str, str], np.ndarray] = {}

    def task(self, instruction: str) -> str:
        if instruction in self.task_of:
            return self.task_of[instruction]
        w = _words(instruction)
        best = max(self.task_of, key=lambda g: (_jaccard(w, _words(g)), g))
        return self.task_of[best]

    def candidates(self, instruction: str, subtask_instruction: str) -> np.ndarray:
        key = (instruction, subtask_instruction)
        if key not in self._cache:
            task = self.task(instruction)
            groups = self.groups[task]
            if self.share_subtasks and any(subtask_instruction in g for g in self.groups.values()):
                idx = [i for t in [task] + sorted(set(self.groups) - {task})
                       for i in self.groups[t].get(subtask_instruction, [])]
            elif subtask_instruction in groups:
                idx = groups[subtask_instruction]
            else:
                w = _words(subtask_instruction)
                score = {s: _jaccard(w, _words(s)) for s in groups}
                top = max(score.values())
                if top == 0:
                    raise LookupError(f"no library window of a subtask like {subtask_instruction!r}")
                idx = sorted(i for s, v in score.items() if v == top for i in groups[s])
            self._cache[key] = np.asarray(idx, np.int64)
        return self._cache[key]


__all__ = ["InstructionIndex"]

"""Context providers: which library windows go into a query's prompt as its N_e demonstrations.

A provider is built over a pool (the library's windows) and the queries, and maps a query index to pool indices:

    provider = make_provider("phase-nn", pool, queries)
    idx = provider(qi, n=3, rng=rng)            # rng=None: deterministic (inference, validation)

Demos are returned farthest first, so the closest demo sits right before the query.

``phase-nn`` — **same-subtask nearest neighbours by phase**, a stand-in until the RD-Encoder retriever lands: windows
of the same task and subtask from *other* episodes, ranked by |phase − query phase|. It reads the subtask label and
the phase, which a deployed robot knows only through a planner; the RD-Encoder ranks from observable inputs.
``wrong-phase`` — the same subtask, farthest in phase (offline diagnostic: does the policy use its context?).
``wrong-task`` — windows of another task (diagnostic).
``retriever`` / ``retriever-no-dtw`` / ``retriever-no-semantic`` — hooks for the RD-Encoder variants: register a
factory with ``register_provider(name, factory)`` once the retriever exists; until then they raise.
"""

from __future__ import annotations

from collections import defaultdict
from typing import Callable

import numpy as np

from models.policy.data import WindowCache

Provider = Callable[..., list[int]]


class _Grouped:
    def __init__(self, pool: WindowCache, queries: WindowCache):
        self.pool, self.queries = pool, queries
        self.groups: dict[tuple[str, str], np.ndarray] = defaultdict(list)
        for i, key in enumerate(zip(pool.task, pool.subtask_name)):
            self.groups[key].append(i)
        self.groups = {k: np.asarray(v) for k, v in self.groups.items()}
        self.by_task: dict[str, np.ndarray] = defaultdict(list)
        for i, t in enumerate(pool.task):
            self.by_task[t].append(i)
        self.by_task = {k: np.asarray(v) for k, v in self.by_task.items()}
        self.pool_episode = np.asarray(pool.episode_id)

    def candidates(self, qi: int) -> np.ndarray:
        q = self.queries
        c = self.groups.get((q.task[qi], q.subtask_name[qi]), np.zeros(0, np.int64))
        return c[self.pool_episode[c] != q.episode_id[qi]] if len(c) else c

    @staticmethod
    def fill(chosen: list[int], n: int, fallback: np.ndarray, rng=None) -> list[int]:
        """Exactly ``n`` demos: repeat the available ones (or take ``fallback``) when there are too few."""
        src = list(chosen) if chosen else [int(i) for i in fallback[:n]]
        if not src:
            raise ValueError("the context pool is empty")
        out = list(src)
        while len(out) < n:
            out.insert(0, src[len(out) % len(src)])
        return out[-n:]


class PhaseNeighbours(_Grouped):
    """Same task + subtask, other episodes, nearest phase. With ``rng``, n are drawn from the 2n nearest."""

    name = "phase-nn"

    def __call__(self, qi: int, n: int, rng: np.random.Generator | None = None) -> list[int]:
        if n == 0:
            return []
        c = self.candidates(qi)
        if len(c):
            d = np.abs(self.pool.phase[c] - self.queries.phase[qi])
            order = c[np.argsort(d, kind="stable")]
            if rng is not None and len(order) > n:
                top = order[: 2 * n]
                pick = rng.choice(len(top), size=n, replace=False)
                order = top[np.sort(pick)]
            chosen = order[:n][::-1].tolist()  # farthest first
        else:
            chosen = []
        return self.fill(chosen, n, self.by_task.get(self.queries.task[qi], np.zeros(0)), rng)


class WrongPhase(_Grouped):
    """Same task + subtask, other episodes, phase farthest from the query's."""

    name = "wrong-phase"

    def __call__(self, qi: int, n: int, rng=None) -> list[int]:
        if n == 0:
            return []
        c = self.candidates(qi)
        d = np.abs(self.pool.phase[c] - self.queries.phase[qi]) if len(c) else np.zeros(0)
        chosen = c[np.argsort(-d, kind="stable")][:n][::-1].tolist() if len(c) else []
        return self.fill(chosen, n, np.arange(len(self.pool)), rng)


class WrongTask(_Grouped):
    """Windows of another task, at a similar phase."""

    name = "wrong-task"

    def __call__(self, qi: int, n: int, rng=None) -> list[int]:
        if n == 0:
            return []
        other = np.flatnonzero(np.asarray(self.pool.task) != self.queries.task[qi])
        if not len(other):
            raise ValueError("wrong-task context needs a pool with another task")
        d = np.abs(self.pool.phase[other] - self.queries.phase[qi])
        return other[np.argsort(d, kind="stable")][:n][::-1].tolist()


def _needs_retriever(name: str):
    def factory(pool, queries):
        raise NotImplementedError(f"context {name!r} needs the RD-Encoder retriever (models/retriever/, issue 7): "
                                  f"register it with models.policy.contexts.register_provider({name!r}, factory); "
                                  "until then train with --context phase-nn")
    return factory


PROVIDERS: dict[str, Callable[[WindowCache, WindowCache], Provider]] = {
    "phase-nn": PhaseNeighbours, "wrong-phase": WrongPhase, "wrong-task": WrongTask,
    **{n: _needs_retriever(n) for n in ("retriever", "retriever-no-dtw", "retriever-no-semantic")},
}


def register_provider(name: str, factory: Callable[[WindowCache, WindowCache], Provider]) -> None:
    PROVIDERS[name] = factory


def make_provider(name: str, pool: WindowCache, queries: WindowCache) -> Provider:
    if name not in PROVIDERS:
        raise ValueError(f"unknown context provider {name!r}; known: {sorted(PROVIDERS)}")
    return PROVIDERS[name](pool, queries)


__all__ = ["PROVIDERS", "PhaseNeighbours", "Provider", "WrongPhase", "WrongTask", "make_provider",
           "register_provider"]

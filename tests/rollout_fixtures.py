"""Shared helpers of the rollout tests: policies wrapped to watch or steer what the runtime does."""

from __future__ import annotations

from collections.abc import Mapping


class Spy:
    """A policy wrapper that keeps every observation and demo list the runtime hands to the policy."""

    def __init__(self, policy, confidences=None, uses_context=None):
        self.policy, self.confidences = policy, list(confidences or [])
        self.observations, self.demos = [], []
        self.chunk_rate = getattr(policy, "chunk_rate", None) or policy.cfg.text.chunk_rate
        if uses_context is not None:
            self.uses_context = uses_context
        elif hasattr(policy, "uses_context"):
            self.uses_context = policy.uses_context

    def reset(self):
        self.policy.reset()

    def infer(self, observation, demos=()):
        self.observations.append(observation)
        self.demos.append(list(demos))
        out = dict(self.policy.infer(observation, demos))
        if self.confidences:
            out["confidence"] = self.confidences.pop(0)
        return out


class SpyContext:
    """A ContextSource wrapper that keeps every query."""

    def __init__(self, source):
        self.source, self.queries = source, []
        self.name = source.name

    def reset(self):
        self.source.reset()

    def retrieve(self, query, n):
        self.queries.append(query)
        return self.source.retrieve(query, n)


class Untouchable(Mapping):
    """Object poses nobody may read: any access fails the test."""

    def _fail(self, *a):
        raise AssertionError("the rollout read the simulator's object poses")

    __getitem__ = __iter__ = __len__ = __contains__ = _fail


def first_subtask_tracker():
    """A tracker that stays on the first subtask (isolates a test from the policy's progress)."""
    from backend.runtime.rollout import SubtaskTracker

    class FirstSubtask(SubtaskTracker):
        name = "first-subtask"

        def current_index(self, observation, info):
            return 0

    return FirstSubtask()


def baby_policy_and_pool(eps):
    """An untrained baby text-action policy and its pool: the library windows of ``eps`` at its image sizes."""
    from library_fixtures import builder, fitted_stats
    from models.policy.configuration_policy import PolicyConfig
    from models.policy.data import WindowCache
    from models.policy.policy import TextActionPolicy

    cfg = PolicyConfig.baby()
    stats, _ = fitted_stats(eps)
    b = builder(eps)
    pool = WindowCache.from_demos([d for e in eps for d in b.from_episode(e)], cfg, {"norm_stats": stats.to_json()})
    return TextActionPolicy.create(cfg, stats, pool.instructions(), seed=0), pool

"""PolicyRolloutSession: the closed loop as a third session type on ``SessionWorker``, for the UI and the API.

    session = PolicyRolloutSession(policy, context=PhaseNNContext(pool)).start()
    done = session.run("SingleArmGrasp", seed=400_000)        # a Future: the last PolicySnapshot
    session.snapshot().confidence, session.snapshot().context_ids
    session.stop_run(); session.stop()

It inherits the worker thread, the pacing (``speed``), the snapshots, ``load`` / ``run`` / ``stop_run``, the
owner's claim and the run's ``.rrd`` (``<time>_policy_<task>_seed<seed>.rrd``) from ``EpisodeSession``; its actor is a
``Rollout`` (``rollout.py``), the same controller ``run_rollout`` drives headless. Every snapshot says
``oracle_subtask``.
"""

from __future__ import annotations

from dataclasses import dataclass

from backend.runtime.episode import EpisodeSession
from backend.runtime.rollout.config import RolloutConfig
from backend.runtime.rollout.rollout import Rollout
from backend.runtime.snapshot import Snapshot


@dataclass(frozen=True)
class PolicySnapshot(Snapshot):
    """A ``Snapshot`` plus the rollout's latest chunk: its index, confidence and the demos it was generated with."""

    chunk_index: int = -1
    confidence: float | None = None
    context_ids: tuple[str, ...] = ()
    context_scores: tuple[float, ...] = ()
    oracle_subtask: bool = True


class PolicyRolloutSession(EpisodeSession):
    """Args:
    policy, context, tracker, rollout_config: as ``Rollout``.
    env_config, speed, recordings_dir, record: as ``EpisodeSession``.
    """

    name = kind = "policy"
    source = "policy rollout"
    snapshot_type = PolicySnapshot

    def __init__(self, policy, context=None, tracker=None, rollout_config: RolloutConfig | None = None, **kw):
        super().__init__(**kw)
        self.rollout = Rollout(policy, context, tracker, rollout_config)
        self._recorder_attached = False

    def begin(self, env) -> None:
        self.rollout.begin(env.instruction, [s.instruction for s in env.episode.subtasks])
        self._recorder_attached = False
        self.publish(chunk_index=-1, confidence=None, context_ids=(), context_scores=(),
                     oracle_subtask=bool(self.rollout.tracker.oracle))

    def act(self, obs):
        if not self._recorder_attached:  # the run's recorder opens after begin()
            self.rollout.attach_recorder(self._run.recorder if self._run is not None else None)
            self._recorder_attached = True
        n = len(self.rollout.chunks)
        action = self.rollout.act(obs, self.env.info())
        if len(self.rollout.chunks) != n:
            c = self.rollout.chunks[-1]
            scores = self.rollout.retrieval.scores if self.rollout.uses_context and self.rollout.retrieval else []
            self.publish(chunk_index=n, confidence=c.confidence, context_ids=tuple(c.demo_ids),
                         context_scores=tuple(float(s) for s in scores))
        return action


__all__ = ["PolicyRolloutSession", "PolicySnapshot"]

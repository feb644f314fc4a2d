"""Closed-loop policy rollouts: observe → retrieve N_e demos for the current subtask → generate a chunk → execute it
at 50 Hz → repeat, headless (``run_rollout``, the CLI's evaluation) or on a ``SessionWorker`` (``PolicyRolloutSession``,
the UI).

    pool = library_pool(data_dir, policy.cfg)                           # the library's micro-demos as windows
    rollout = Rollout(policy, PhaseNNContext(pool), OracleTracker(), RolloutConfig(n_context=3))
    result = run_rollout(make_env("SingleArmGrasp"), 400_000, rollout, recordings_dir)
    result.success, result.failure_kind, result.oracle_subtask, result.recording      # .rrd with chunks + demos

Modules: ``config`` (RolloutConfig), ``observation`` (what the policy may see), ``context`` (ContextSource,
ContextQuery, PhaseNNContext), ``retriever_context`` (RetrieverContext: the RD-Encoder), ``tracker`` (SubtaskTracker, OracleTracker), ``execution`` (chunk labels → 50 Hz),
``rollout`` (Rollout, run_rollout, RolloutResult), ``record`` (the chunk/confidence/retrieval entities of the .rrd),
``session`` (PolicyRolloutSession), ``pool`` (library_pool), ``evaluate`` (``icivla policy eval``), ``wilson``.
"""

from backend.runtime.rollout.config import RolloutConfig
from backend.runtime.rollout.context import ContextQuery, ContextSource, PhaseNNContext, Retrieval
from backend.runtime.rollout.execution import expand_chunk
from backend.runtime.rollout.observation import POLICY_OBSERVATION_KEYS, policy_observation
from backend.runtime.rollout.pool import library_pool
from backend.runtime.rollout.retriever_context import RetrieverContext
from backend.runtime.rollout.rollout import Rollout, RolloutResult, run_rollout
from backend.runtime.rollout.session import ContextSwitch, PolicyRolloutSession, PolicySnapshot, RolloutOrder
from backend.runtime.rollout.tracker import OracleTracker, SubtaskState, SubtaskTracker
from backend.runtime.rollout.wilson import wilson_interval

__all__ = [
    "ContextQuery", "ContextSource", "ContextSwitch", "OracleTracker", "POLICY_OBSERVATION_KEYS", "PhaseNNContext", "PolicyRolloutSession",
    "PolicySnapshot", "Retrieval", "RetrieverContext", "Rollout", "RolloutConfig", "RolloutOrder", "RolloutResult", "SubtaskState", "SubtaskTracker",
    "expand_chunk", "library_pool", "policy_observation", "run_rollout", "wilson_interval",
]

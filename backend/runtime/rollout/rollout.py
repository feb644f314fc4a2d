"""The closed loop: observe → retrieve N_e demos for the current subtask → generate a chunk → execute it at 50 Hz →
repeat, until success, failure or stop.

    rollout = Rollout(policy, PhaseNNContext(pool), OracleTracker(), RolloutConfig())
    result = run_rollout(env, seed, rollout, recordings_dir="data/recordings")   # headless (CLI, evaluation)
    result.success, result.failure_kind, result.recording

``Rollout`` is the per-episode controller: ``begin`` once after a reset, ``act(env_obs, info)`` → the (14,) action of
every control step. ``run_rollout`` drives it on an env with a plain loop; ``PolicyRolloutSession`` drives the same
controller on a ``SessionWorker`` tick (the UI). The policy is any object with ``reset()`` and
``infer(observation, demos) -> {"actions": (k, 14), "confidence": ..., ...}`` whose chunk labels are
``chunk_rate`` control steps apart (``TextActionPolicy``, ``NNReplayPolicy``); it sees only
``observation.policy_observation`` (images, proprio, instructions) and the retrieved demos.

Context: retrieved at the first chunk and whenever the tracker's subtask changed since the last retrieval; kept
otherwise (with ``RolloutConfig.retrieve = "chunk"``, or for a policy with ``retrieves_every_chunk``: retrieved
for every chunk). A chunk whose confidence is below ``confidence_threshold`` and whose context was retrieved for an
earlier observation is discarded: the context is retrieved for the current observation and the chunk generated
again (once).
A policy with ``uses_context = False`` (nearest-neighbour replay) gets no demos and is never refreshed.
"""

from __future__ import annotations

import logging
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from backend.runtime.rollout import record
from backend.runtime.rollout.config import RolloutConfig
from backend.runtime.rollout.context import ContextQuery, ContextSource, Retrieval
from backend.runtime.rollout.execution import expand_chunk
from backend.runtime.rollout.observation import policy_observation
from backend.runtime.rollout.tracker import OracleTracker, SubtaskState, SubtaskTracker

log = logging.getLogger(__name__)

ORDER_VIOLATION, TIME_LIMIT, STOPPED, DIVERGED, INVALID_ACTION = (
    "order violation", "time limit", "stopped", "physics diverged", "invalid action")
# Why a context was retrieved: the first chunk, the tracker's subtask changed, a chunk's confidence fell below the
# threshold with a context retrieved for an earlier observation.
START, SUBTASK_CHANGED, LOW_CONFIDENCE = "start", "subtask-changed", "low-confidence"
NEXT_CHUNK = "next-chunk"  # retrieved again for a chunk of the same subtask (retrieve "chunk")
RETRIEVAL_REASONS = (START, SUBTASK_CHANGED, LOW_CONFIDENCE, NEXT_CHUNK)


def chunk_rate_of(policy) -> int:
    """Control steps between a policy's chunk labels (``policy.chunk_rate`` or its config's ``text.chunk_rate``)."""
    rate = getattr(policy, "chunk_rate", None)
    if rate is None:
        cfg = getattr(policy, "cfg", None)
        rate = getattr(getattr(cfg, "text", None), "chunk_rate", None)
    if rate is None:
        raise ValueError(f"{type(policy).__name__} says neither chunk_rate nor cfg.text.chunk_rate")
    return int(rate)


@dataclass
class ChunkRecord:
    step: int  # control step of the observation the chunk was generated from
    subtask_index: int
    confidence: float | None
    confidence_min: float | None
    n_context: int
    demo_ids: list[str]
    refreshed: bool  # generated again after a low-confidence first attempt
    latency_s: float  # retrieval + generation


@dataclass
class RetrievalRecord:
    step: int
    reason: str  # START | SUBTASK_CHANGED | LOW_CONFIDENCE
    subtask_index: int
    ids: list[str]
    scores: list[float]


class Rollout:
    """Args:
    policy: ``reset()`` + ``infer(observation, demos)``.
    context: where demos come from (None: the policy runs without context).
    tracker: the current subtask (None: ``OracleTracker``).
    config: ``RolloutConfig``.
    audit: for a policy that takes no context, a source whose N_e references are retrieved for the operator only
        (at the start and at each subtask change; ``audits``, the latest last) and never put into the prompt:
        what the retriever would pick, phase by phase. Ignored when the policy takes context.
    """

    def __init__(self, policy, context: ContextSource | None = None, tracker: SubtaskTracker | None = None,
                 config: RolloutConfig | None = None, audit: ContextSource | None = None):
        self.policy, self.context = policy, context
        self.tracker = tracker or OracleTracker()
        self.config = config or RolloutConfig()
        self.rate = chunk_rate_of(policy)
        self.uses_context = (getattr(policy, "uses_context", True) and context is not None
                             and self.config.n_context > 0)
        self.every_chunk = self.uses_context and (self.config.retrieve == "chunk"
                                                  or bool(getattr(policy, "retrieves_every_chunk", False)))
        self.audit = audit if not self.uses_context and self.config.n_context > 0 else None
        self.recorder = None
        self.begin("", [])

    # ------------------------------------------------------------------ episode
    def begin(self, instruction: str, subtasks: list[str], recorder=None) -> None:
        """A new episode (after the env's reset)."""
        self.instruction, self.subtasks = instruction, list(subtasks)
        self.policy.reset()
        self.tracker.reset(instruction, subtasks)
        if self.context is not None:
            self.context.reset()
        if self.audit is not None:
            self.audit.reset()
        self.audits: list[RetrievalRecord] = []  # references retrieved for the operator only, the latest last
        self.queue: list[np.ndarray] = []
        self.state: SubtaskState | None = None
        self.retrieval: Retrieval | None = None
        self._retrieved_at = -1  # step of the observation the context was retrieved for
        self._retrieved_subtask = -1
        self.chunks: list[ChunkRecord] = []
        self.retrievals: list[RetrievalRecord] = []
        self.policy_s = 0.0
        self.last_action: np.ndarray | None = None
        self.last_output: dict | None = None  # the policy's answer for the latest chunk
        self.recorder = None
        if recorder is not None:
            self.attach_recorder(recorder)

    def info(self) -> dict:
        """What this rollout is, for results and recordings."""
        return {"policy": getattr(self.policy, "name", type(self.policy).__name__),
                "context": self.context.name if self.uses_context else None,
                "retrieve_every_chunk": self.every_chunk,
                "tracker": self.tracker.name, "oracle_subtask": bool(self.tracker.oracle),
                "chunk_rate": self.rate, "config": self.config.to_dict()}

    def attach_recorder(self, recorder) -> None:
        self.recorder = recorder
        if recorder is not None:
            self._safe(record.log_info, recorder, self.info())

    def act(self, env_obs, info: dict) -> np.ndarray:
        """The action for this control step, from the observation after the last step and the env's ``info``
        (read by an oracle tracker only)."""
        # planning needs the cameras (raises without them); between camera frames (``wants_frame``) the tracker holds
        obs = policy_observation(env_obs, self.instruction, "", require_images=not self.queue,
                                 last_action=self.last_action)
        self.state = self.tracker.update(obs, info)
        if self.state.index >= len(self.subtasks) and self.last_action is not None:
            return self.last_action  # every subtask done: the env ends the episode at this step
        if not self.queue:
            obs["subtask_instruction"] = self.state.instruction
            self._plan(obs, int(info["step"]))
        self.last_action = self.queue.pop(0)
        return self.last_action

    def wants_frame(self, step: int) -> bool:
        """Whether the observation after control step ``step`` needs camera images: the next ``act`` plans a chunk
        (the queue is empty), or ``step`` is on the ``frame_every`` grid (tracker, recording)."""
        return not self.queue or step % self.config.frame_every == 0

    # ------------------------------------------------------------------ one chunk
    def _query(self, obs: dict, step: int) -> ContextQuery:
        s = self.state
        return ContextQuery(images=obs["images"], proprio=obs["proprio"], instruction=obs["instruction"],
                            subtask_instruction=obs["subtask_instruction"], subtask_index=s.index,
                            steps_in_subtask=s.steps_in_subtask, step=step)

    def _retrieve(self, obs: dict, step: int, reason: str) -> None:
        got = self.context.retrieve(self._query(obs, step), self.config.n_context)
        self.retrieval, self._retrieved_at, self._retrieved_subtask = got, step, self.state.index
        self.retrievals.append(RetrievalRecord(step, reason, self.state.index, list(got.ids),
                                               [float(s) for s in got.scores]))
        if self.recorder is not None:
            self._safe(record.log_retrieval, self.recorder, reason, got.ids, got.scores)

    def _audit(self, obs: dict, step: int) -> None:
        got = self.audit.retrieve(self._query(obs, step), self.config.n_context)
        reason = START if not self.audits else SUBTASK_CHANGED
        scores = [float(s) for s in got.scores]
        self.audits.append(RetrievalRecord(step, reason, self.state.index, list(got.ids), scores))
        if self.recorder is not None:
            self._safe(record.log_retrieval, self.recorder, f"audit, not in the prompt — {reason}", got.ids, scores)

    def _plan(self, obs: dict, step: int) -> None:
        if self.audit is not None and (not self.audits or self.audits[-1].subtask_index != self.state.index):
            self._audit(obs, step)  # before the clock: the chunk's latency is the policy's
        t0 = time.perf_counter()
        if self.uses_context:
            if self.retrieval is None:
                self._retrieve(obs, step, START)
            elif self._retrieved_subtask != self.state.index:
                self._retrieve(obs, step, SUBTASK_CHANGED)
            elif self.every_chunk:
                self._retrieve(obs, step, NEXT_CHUNK)
        out = self._infer(obs)
        conf = self._confidence(out)
        refreshed = False
        if (self.uses_context and conf is not None and conf < self.config.confidence_threshold
                and self._retrieved_at < step):
            self._retrieve(obs, step, LOW_CONFIDENCE)
            out, refreshed = self._infer(obs), True
            conf = self._confidence(out)
        self.last_output = out
        actions = np.asarray(out["actions"], np.float64)
        steps = expand_chunk(actions, self.rate, self.config.execution)
        if self.config.execute_steps is not None:
            steps = steps[: self.config.execute_steps]
        self.queue = list(steps)
        latency = time.perf_counter() - t0
        self.policy_s += latency
        demos = self.retrieval.ids if self.uses_context else []
        self.chunks.append(ChunkRecord(step, self.state.index, conf, _opt_float(out.get("confidence_min")),
                                       len(demos), list(demos), refreshed, latency))
        if self.recorder is not None:
            self._safe(record.log_chunk, self.recorder, len(self.chunks) - 1, self.state.index, out, conf,
                       len(demos), latency, refreshed)

    def _infer(self, obs: dict) -> dict:
        demos = self.retrieval.demos if self.uses_context else []
        out = self.policy.infer(obs, demos)
        a = np.asarray(out["actions"])
        if a.ndim != 2 or a.shape[1] != len(obs["proprio"]) or not np.all(np.isfinite(a)):
            raise ValueError(f"{type(self.policy).__name__}.infer returned actions of shape {a.shape} "
                             f"(need (k, {len(obs['proprio'])}) finite)")
        return out

    def _confidence(self, out: dict) -> float | None:
        return _opt_float(out.get(self.config.confidence_key))

    def _safe(self, fn, *args) -> None:
        try:
            fn(*args)
        except Exception:  # a recording problem never stops the rollout
            log.exception("rollout: could not log to the recording")

    # ------------------------------------------------------------------ summary
    def summary(self) -> dict:
        confs = [c.confidence for c in self.chunks if c.confidence is not None]
        return {"chunks": len(self.chunks), "retrievals": len(self.retrievals),
                "refreshes": sum(c.refreshed for c in self.chunks),
                "mean_confidence": float(np.mean(confs)) if confs else None,
                "min_confidence": float(np.min(confs)) if confs else None, "policy_s": self.policy_s}


def _opt_float(x) -> float | None:
    return None if x is None else float(x)


@dataclass
class RolloutResult:
    """One episode's outcome. ``failure_kind``: order violation / time limit / stopped / physics diverged / invalid
    action (None on success); ``failure``: the detail."""

    task: str
    seed: int
    success: bool
    failure_kind: str | None
    failure: str | None
    steps: int
    subtasks_done: int
    n_subtasks: int
    oracle_subtask: bool
    chunks: int
    retrievals: int
    refreshes: int
    mean_confidence: float | None
    min_confidence: float | None
    policy_s: float
    wall_s: float
    recording: str | None = None
    chunk_log: list[dict] = field(default_factory=list)
    retrieval_log: list[dict] = field(default_factory=list)

    def to_dict(self, logs: bool = False) -> dict:
        d = asdict(self)
        if not logs:
            d.pop("chunk_log"), d.pop("retrieval_log")
        return d


def _with_frame(env, obs, lazy: bool):
    return replace(obs, images=env.render()) if lazy else obs


def run_rollout(env, seed: int, rollout: Rollout, recordings_dir: str | Path | None = None, stop=None,
                kind: str = "policy", subtasks: list[str] | None = None) -> RolloutResult:
    """Reset ``env`` to ``seed`` and run ``rollout`` until success, failure, the step limit or ``stop`` (a
    ``threading.Event``) is set. With ``recordings_dir`` the episode is recorded to
    ``<dir>/<time>_<kind>_<task>_seed<seed>.rrd``. ``subtasks``: the ordered subtask instructions the rollout is
    told (e.g. the instruction planner's plan, ``icivla eval adapt``); None: the scene's own. Success is always the
    scene's."""
    from backend.runtime.recording import RunRecorder
    from sim.errors import InvalidActionError, PhysicsDivergedError

    t0 = time.perf_counter()
    lazy = not env.config.render  # render only the frames something reads (RolloutConfig.frame_every)
    obs = _with_frame(env, env.reset(seed=seed), lazy)
    info = env.info()
    subtasks = list(subtasks) if subtasks is not None else [s.instruction for s in env.episode.subtasks]
    rec = None
    if recordings_dir is not None:
        rec = RunRecorder.create(recordings_dir, kind, env.task.name, seed)
        rec.log_episode(env.instruction, subtasks, task=env.task.name, seed=seed, source="policy rollout",
                        oracle_subtask=bool(rollout.tracker.oracle))
        rec.log_env_step(obs, info, env.last_action)
    rollout.begin(env.instruction, subtasks, recorder=rec)
    limit = min(rollout.config.max_steps or env.max_steps, env.max_steps)
    kind_, detail = None, None
    try:
        while True:
            if stop is not None and stop.is_set():
                kind_, detail = STOPPED, "stopped"
                break
            try:
                obs, info = env.step(rollout.act(obs, info))
                if lazy and rollout.wants_frame(env.step_count):
                    obs = _with_frame(env, obs, True)
            except PhysicsDivergedError as e:
                kind_, detail = DIVERGED, str(e)
                break
            except InvalidActionError as e:
                kind_, detail = INVALID_ACTION, str(e)
                break
            if rec is not None:
                rec.log_env_step(obs, info, env.last_action)
            if info["terminated"]:
                if not info["success"]:
                    kind_, detail = ORDER_VIOLATION, info["failure"]
                break
            if env.step_count >= limit:
                kind_, detail = TIME_LIMIT, f"time limit ({limit} steps)"
                break
    except BaseException as e:
        if rec is not None:
            rec.close(f"error: {type(e).__name__}: {e}")
        raise
    success = kind_ is None and bool(info["success"])
    path = None
    if rec is not None:
        path = str(rec.close("success" if success else f"failed: {kind_}: {detail}"))
    s = rollout.summary()
    return RolloutResult(
        task=env.task.name, seed=int(seed), success=success, failure_kind=kind_, failure=detail,
        steps=env.step_count, subtasks_done=int(info["subtask_index"]), n_subtasks=len(env.episode.subtasks),
        oracle_subtask=bool(rollout.tracker.oracle), chunks=s["chunks"], retrievals=s["retrievals"],
        refreshes=s["refreshes"], mean_confidence=s["mean_confidence"], min_confidence=s["min_confidence"],
        policy_s=s["policy_s"], wall_s=time.perf_counter() - t0, recording=path,
        chunk_log=[asdict(c) for c in rollout.chunks], retrieval_log=[asdict(r) for r in rollout.retrievals])


__all__ = ["ChunkRecord", "DIVERGED", "INVALID_ACTION", "LOW_CONFIDENCE", "ORDER_VIOLATION", "RETRIEVAL_REASONS",
           "Rollout", "RolloutResult", "RetrievalRecord", "START", "STOPPED", "SUBTASK_CHANGED", "TIME_LIMIT",
           "chunk_rate_of", "run_rollout"]

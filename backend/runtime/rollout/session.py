"""PolicyRolloutSession: the closed loop as a third session type on ``SessionWorker``, for the UI and the API.

    session = PolicyRolloutSession(policy, context=PhaseNNContext(pool)).start()
    done = session.run("SingleArmGrasp", seed=400_000)        # a Future: the last PolicySnapshot
    session.snapshot().confidence, session.snapshot().references, session.snapshot().switches
    session.stop_run(); session.stop()

    # a run with its own controller on a scene that fits a plan (what ``backend.runtime.runs.RunManager`` sends):
    done = session.start_rollout(RolloutOrder(make_rollout, "SortCubes", seeds=(400_000, 400_001),
                                              fits=lambda episode: ..., run_id="run-1"))

It inherits the worker thread, the pacing (``speed``), the snapshots, ``load`` / ``run`` / ``stop_run``, the
owner's claim and the run's ``.rrd`` (``<time>_policy_<task>_seed<seed>.rrd``) from ``EpisodeSession``; its actor is a
``Rollout`` (``rollout.py``), the same controller ``run_rollout`` drives headless. Every snapshot says
``oracle_subtask``; a run ends at ``RolloutConfig.max_steps`` when that is below the task's limit.

References: what the latest chunk was generated from, closest first. A policy prompted with retrieved demos (``uses_context``)
shows its context (``reference_kind`` "retrieved", cosine / phase scores, higher = closer); nearest-neighbour replay,
which takes no context, shows the library window whose chunk it copies ("replayed", scores are its distances, lower
= closer). ``switches`` is the timeline of reference changes: every retrieval with its reason (start /
subtask-changed / low-confidence); for a replaying policy, its first chunk and every subtask change.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from backend.runtime.episode import EpisodeSession
from backend.runtime.rollout import record
from backend.runtime.rollout.config import RolloutConfig
from backend.runtime.rollout.rollout import START, SUBTASK_CHANGED, Rollout
from backend.runtime.snapshot import Snapshot

RETRIEVED, REPLAYED, AUDITED, NO_REFERENCES = "retrieved", "replayed", "audited", "none"


@dataclass(frozen=True)
class ContextSwitch:
    """The references changed at control step ``step`` for ``reason`` (start / subtask-changed / low-confidence),
    on subtask ``subtask_index``; ``ids`` / ``scores`` are the new references."""

    step: int
    reason: str
    subtask_index: int
    ids: tuple[str, ...]
    scores: tuple[float, ...]


@dataclass(frozen=True)
class PolicySnapshot(Snapshot):
    """A ``Snapshot`` plus the rollout's latest chunk: its index, confidence, the demos it was generated with
    (``context_ids`` / ``context_scores``, prompt order: farthest first), its references (closest first;
    ``reference_kind``: retrieved / replayed / audited — retrieved for the operator, not in the prompt of a policy
    that takes no context — / none) and the timeline of reference switches (ids closest first).

    Args:
        run_id: the id the caller gave the run (``RolloutOrder.run_id``), published before its env is loaded.
        recording: the run's ``.rrd`` path (complete once the run has ended).
        policy: the policy's name; context: the context source's name (None: the policy runs without one).
        tracker_index: the subtask the rollout's tracker is on — what the policy is told, the learned detector's
            estimate unless ``oracle_subtask`` (None before the first step). ``subtask_index`` stays the
            simulator's progress: the outcome, never shown as the planner's state.
    """

    chunk_index: int = -1
    confidence: float | None = None
    context_ids: tuple[str, ...] = ()
    context_scores: tuple[float, ...] = ()
    oracle_subtask: bool = True
    run_id: str | None = None
    references: tuple[str, ...] = ()
    reference_scores: tuple[float, ...] = ()
    reference_kind: str = NO_REFERENCES
    switches: tuple[ContextSwitch, ...] = ()
    refreshes: int = 0
    recording: str | None = None
    policy: str = ""
    context: str | None = None
    tracker_index: int | None = None


@dataclass
class RolloutOrder:
    """One run as the caller wants it.

    Args:
        rollout: the controller (policy, context source, tracker, config) for this run, or a callable making it (on
            the worker thread, so a policy in use by the run before is never reset from another thread).
        task: the scene.
        seed: the scene's seed; None: the first of ``seeds`` whose episode ``fits`` (else the first of ``seeds``).
        seeds: candidate seeds when ``seed`` is None.
        fits: sim ``Episode`` → whether that scene is what the caller asked for (e.g. the plan's subtasks).
        on_episode: called with the episode the run got, on the worker thread, before the first step; returns a
            dict logged to the run's recording (``record.PLAN``), or None.
        instruction: the global instruction given to the policy (None: the episode's own).
        run_id: published in every snapshot of this run.
    """

    rollout: object
    task: str
    seed: int | None = None
    seeds: tuple[int, ...] = ()
    fits: Callable | None = None
    on_episode: Callable | None = None
    instruction: str | None = None
    run_id: str | None = None


class PolicyRolloutSession(EpisodeSession):
    """Args:
    policy, context, tracker, rollout_config: as ``Rollout`` (policy None: only ``start_rollout`` runs).
    env_config, speed, recordings_dir, record: as ``EpisodeSession``.
    """

    name = kind = "policy"
    source = "policy rollout"
    snapshot_type = PolicySnapshot

    def __init__(self, policy=None, context=None, tracker=None, rollout_config: RolloutConfig | None = None, **kw):
        super().__init__(**kw)
        self.rollout = Rollout(policy, context, tracker, rollout_config) if policy is not None else None
        self._order: RolloutOrder | None = None
        self._plan: dict | None = None  # what the order's on_episode returned for this run
        self._recorder_attached = False
        self._seen_retrievals = 0

    # --- commands (any thread) ---------------------------------------------------------------------------------
    def run(self, task: str, seed: int = 0):
        if self.rollout is None:
            raise RuntimeError("this PolicyRolloutSession has no policy: use start_rollout(RolloutOrder(...))")
        return super().run(task, seed)

    def start_rollout(self, order: RolloutOrder):
        """Claim the sim and run ``order`` (ends a run in progress). Future → the last PolicySnapshot."""
        self.claim()
        return self._command(self._do_rollout, order)

    # --- worker thread -----------------------------------------------------------------------------------------
    def _do_run(self, task: str, seed: int):
        self._order = None  # a plain run(): the episode's own instruction, no run id
        return super()._do_run(task, seed)

    def _do_rollout(self, order: RolloutOrder):
        self._end_run("stopped")
        self.rollout = order.rollout if isinstance(order.rollout, Rollout) else order.rollout()
        self._order, self._plan = order, None
        self.publish(run_id=order.run_id, status="loading", task=order.task, error=None, recording=None)
        seed = order.seed if order.seed is not None else self._pick_seed(order)
        return super()._do_run(order.task, seed)

    def _pick_seed(self, order: RolloutOrder) -> int:
        if not order.seeds:
            raise ValueError("a RolloutOrder without a seed needs candidate seeds")
        env = self.build_env(order.task)
        if order.fits is not None:
            for s in order.seeds:
                env.reset(seed=s)
                if order.fits(env.episode):
                    return int(s)
        return int(order.seeds[0])

    def step_limit(self, env) -> int:
        limit = self.rollout.config.max_steps if self.rollout is not None else None
        return min(limit, env.max_steps) if limit else env.max_steps

    def begin(self, env) -> None:
        subtasks = [s.instruction for s in env.episode.subtasks]
        o = self._order
        instruction = (o.instruction if o is not None else None) or env.instruction
        self._plan = o.on_episode(env.episode) if o is not None and o.on_episode is not None else None
        self.rollout.begin(instruction, subtasks)
        self._recorder_attached = False
        self._seen_retrievals = 0
        r = self.rollout
        self.publish(chunk_index=-1, confidence=None, context_ids=(), context_scores=(), references=(),
                     reference_scores=(), reference_kind=NO_REFERENCES, switches=(), refreshes=0, tracker_index=None,
                     instruction=instruction, oracle_subtask=bool(r.tracker.oracle),
                     run_id=o.run_id if o is not None else None,
                     policy=getattr(r.policy, "name", type(r.policy).__name__),
                     context=r.context.name if r.uses_context else None)

    def _open_recorder(self, env):
        rec = super()._open_recorder(env)
        self.publish(recording=str(rec.path) if rec is not None else None)
        return rec

    def act(self, obs):
        if not self._recorder_attached:  # the run's recorder opens after begin()
            rec = self._run.recorder if self._run is not None else None
            self.rollout.attach_recorder(rec)
            if rec is not None and self._plan:
                self.rollout._safe(record.log_plan, rec, self._plan)
            self._recorder_attached = True
        n = len(self.rollout.chunks)
        action = self.rollout.act(obs, self.env.info())
        if len(self.rollout.chunks) != n:
            self._publish_chunk(n)
        return action

    def scene_state(self, info: dict) -> dict:
        state = self.rollout.state if self.rollout is not None else None
        return super().scene_state(info) | {"tracker_index": None if state is None else state.index}

    def _publish_chunk(self, n: int) -> None:
        r, c = self.rollout, self.rollout.chunks[-1]
        s = self.snapshot()
        switches = list(s.switches)
        if r.uses_context and r.retrieval is not None:
            kind, (refs, scores) = RETRIEVED, self._follow(r.retrieval, r.retrievals, switches)
        elif r.audits:  # shown for the operator, not in the policy's prompt
            kind, (refs, scores) = AUDITED, self._follow(r.audits[-1], r.audits, switches)
        else:
            out = r.last_output or {}
            refs = tuple(out.get("neighbours") or ([out["demo_id"]] if out.get("demo_id") else []))
            scores = tuple(float(x) for x in out.get("neighbour_distances") or [])
            kind = REPLAYED if refs else NO_REFERENCES
            if refs and (not switches or switches[-1].subtask_index != c.subtask_index):
                switches.append(ContextSwitch(c.step, START if not switches else SUBTASK_CHANGED, c.subtask_index,
                                              refs, scores))
        self.publish(chunk_index=n, confidence=c.confidence, context_ids=tuple(c.demo_ids),
                     context_scores=tuple(reversed(scores)) if kind == RETRIEVED else (), references=refs, reference_scores=scores,
                     reference_kind=kind, switches=tuple(switches), refreshes=sum(x.refreshed for x in r.chunks))

    def _follow(self, retrieval, records, switches: list) -> tuple[tuple, tuple]:
        """The latest references of ``retrieval`` (a Retrieval or a RetrievalRecord, both farthest first) closest
        first, and their scores; the ``records`` not seen yet are appended to ``switches``."""
        for rr in records[self._seen_retrievals:]:
            switches.append(ContextSwitch(rr.step, rr.reason, rr.subtask_index, tuple(reversed(rr.ids)),
                                          tuple(float(x) for x in reversed(rr.scores))))
        self._seen_retrievals = len(records)
        return tuple(reversed(retrieval.ids)), tuple(float(x) for x in reversed(retrieval.scores))


__all__ = ["AUDITED", "ContextSwitch", "NO_REFERENCES", "PolicyRolloutSession", "PolicySnapshot", "REPLAYED", "RETRIEVED",
           "RolloutOrder"]

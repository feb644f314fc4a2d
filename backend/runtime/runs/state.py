"""What a run looks like from outside (the API, the Instruct panel): ``RunState`` and its parts, immutable, built from
the rollout session's ``PolicySnapshot`` while the run is live and frozen when it ends.

    state = manager.get(run_id)
    state.status            # queued / running / succeeded / failed / stopped
    state.subtask_index, state.subtask_instruction, state.confidence
    state.references        # the current references: demo id, subtask, score (retrieved) or distance (replayed)
    state.events            # every reference switch: step, reason (start / subtask-changed / low-confidence)
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

QUEUED, RUNNING, SUCCEEDED, FAILED, STOPPED = STATUSES = ("queued", "running", "succeeded", "failed", "stopped")
ENDED = (SUCCEEDED, FAILED, STOPPED)


@dataclass(frozen=True)
class RunReference:
    """One reference of the latest chunk.

    Args:
        rank: 1 = the closest (the demo right before the query in the prompt; nn-replay: the window it copies).
        score: the context source's similarity (higher = closer) for retrieved demos, else None.
        distance: nn-replay's distance (lower = closer), else None.
    """

    rank: int
    demo_id: str
    episode_id: str
    task: str
    subtask_index: int
    subtask_instruction: str
    score: float | None
    distance: float | None


@dataclass(frozen=True)
class RunEvent:
    """The references changed at control step ``step`` on subtask ``subtask_index`` because of ``reason``
    (start / subtask-changed / low-confidence); ``demo_ids`` / ``scores`` as the session gave them."""

    step: int
    reason: str
    subtask_index: int
    demo_ids: tuple[str, ...]
    scores: tuple[float, ...]


@dataclass(frozen=True)
class RunPlan:
    """The planner's answer (``models.planner.instruction.Plan``) as the run keeps it."""

    task: str | None
    instruction: str
    subtasks: tuple[str, ...]
    source: str
    score: float
    matched: str
    unresolved: tuple[str, ...] = ()

    @classmethod
    def of(cls, plan) -> "RunPlan":
        return cls(plan.task, plan.instruction, tuple(plan.subtasks), plan.source, float(plan.score),
                   str(plan.matched), tuple(getattr(plan, "unresolved", ()) or ()))


@dataclass(frozen=True)
class RunState:
    """Args:
    id: the run's id. status: one of ``STATUSES``. message: one line for the user (the outcome once ended).
    instruction: the operator's text; plan: what the planner made of it; plan_matches_scene: the scene's episode
        has exactly the plan's subtasks (False: the oracle follows the scene's own subtasks, the message says so).
    task / seed: the scene. scene_instruction: the global instruction the policy was given (the scene's template
        of the planned task). subtasks: the subtasks the run follows (the oracle's).
    policy / policy_description / context: what acts, and where its references come from.
    n_context: N_e. oracle_subtask: the subtask comes from the simulator's predicates (not a learned tracker).
    step / max_steps: control steps so far / the run's limit. subtask_index: the current subtask as the run's
        subtask tracker sees it — the learned detector's estimate unless ``oracle_subtask``; == len(subtasks) once
        the run has succeeded. subtasks_done: the subtasks the simulator's predicates count as done (the outcome,
        what the messages report). confidence: the latest chunk's (None: the policy gives none). chunk_index: the latest
        chunk (-1: none yet). refreshes: chunks regenerated after a low-confidence refresh.
    reference_kind: "retrieved" (the context the policy was prompted with), "audited" (what the served retriever
        picks for the current subtask, shown while a policy trained without context runs; not in its prompt),
        "replayed" (nn-replay's copied window)
        or "none". references / events: see ``RunReference`` / ``RunEvent``.
    recording: the run's .rrd file name (complete once ``rrd_ready``).
    created / ended: [s since the epoch].
    """

    id: str
    status: str
    message: str
    instruction: str
    plan: RunPlan
    task: str
    seed: int | None = None
    plan_matches_scene: bool | None = None
    scene_instruction: str = ""
    subtasks: tuple[str, ...] = ()
    policy: str = ""
    policy_description: str = ""
    context: str | None = None
    n_context: int = 0
    oracle_subtask: bool = True
    step: int = 0
    max_steps: int = 0
    subtask_index: int = 0
    subtasks_done: int = 0
    confidence: float | None = None
    chunk_index: int = -1
    refreshes: int = 0
    reference_kind: str = "none"
    references: tuple[RunReference, ...] = ()
    events: tuple[RunEvent, ...] = ()
    recording: str | None = None
    rrd_ready: bool = False
    created: float = 0.0
    ended: float | None = None
    frame: int = field(default=0, compare=False)  # the session frame this state was built from (changes = news)

    @property
    def active(self) -> bool:
        return self.status not in ENDED

    @property
    def subtask_instruction(self) -> str | None:
        i = self.subtask_index
        return self.subtasks[i] if 0 <= i < len(self.subtasks) else None

    def to_dict(self) -> dict:
        d = asdict(self)
        d["subtask_instruction"] = self.subtask_instruction
        return d


__all__ = ["ENDED", "FAILED", "QUEUED", "RUNNING", "RunEvent", "RunPlan", "RunReference", "RunState", "STATUSES",
           "STOPPED", "SUCCEEDED"]

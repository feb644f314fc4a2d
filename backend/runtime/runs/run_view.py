"""What a run looks like from outside: ``run_state`` turns the rollout session's snapshot into the ``RunState`` the
API, the Instruct panel and the websocket show — status and its one-line message, the current subtask (the tracker's,
what the policy is told) beside the simulator's count (the outcome), references and their switches.

    state = run_state(run, session.snapshot(), oracle=config.tracker == "oracle")
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from backend.runtime.rollout.session import PolicySnapshot
from backend.runtime.runs.policies import PolicyChoice
from backend.runtime.runs.state import (
    FAILED, QUEUED, RUNNING, STOPPED, SUCCEEDED, RunEvent, RunReference, RunState,
)


def run_state(run, s: PolicySnapshot | None, oracle: bool) -> RunState:
    """``run``: the manager's record of it (id, instruction, plan, task, plan_matches, choice, n_context, created);
    ``s``: the session's snapshot while it is this run's (None: not started, or no longer the session's);
    ``oracle``: the runs' tracker is the simulator's predicates (what a state says before its snapshot does)."""
    c = run.choice
    base = RunState(id=run.id, status=QUEUED, message="queued: loading the scene", instruction=run.instruction,
                    plan=run.plan, task=run.task, plan_matches_scene=run.plan_matches, policy=c.name,
                    policy_description=c.description, context=getattr(c.context, "name", None),
                    n_context=run.n_context, oracle_subtask=oracle, created=run.created)
    if s is None or s.status in ("idle", "loading", "ready"):
        return replace(base, seed=s.seed if s is not None else None) if s is not None else base
    refs = tuple(_reference(c, i, d, sc, s.reference_kind)
                 for i, (d, sc) in enumerate(zip(s.references, _pad(s)), 1))
    events = tuple(RunEvent(w.step, w.reason, w.subtask_index, w.ids, w.scores) for w in s.switches)
    status, message = _outcome(run, s)
    current = len(s.subtasks) if status == SUCCEEDED else _current(s)
    return replace(base, status=status, message=message, seed=s.seed, scene_instruction=s.instruction,
                   subtasks=tuple(s.subtasks), oracle_subtask=s.oracle_subtask, step=s.step,
                   max_steps=s.max_steps, subtask_index=current, subtasks_done=s.subtask_index,
                   confidence=s.confidence, chunk_index=s.chunk_index, refreshes=s.refreshes,
                   reference_kind=s.reference_kind, references=refs, events=events, context=s.context,
                   recording=Path(s.recording).name if s.recording else None, frame=s.frame)


def _current(s: PolicySnapshot) -> int:
    """The subtask the run's tracker is on (what the policy is told); the simulator's before its first step."""
    return s.subtask_index if s.tracker_index is None else s.tracker_index


def _pad(s: PolicySnapshot) -> list:
    scores = list(s.reference_scores)
    return scores + [None] * (len(s.references) - len(scores))


def _reference(c: PolicyChoice, rank: int, demo_id: str, score, kind: str) -> RunReference:
    info = c.demo_info(demo_id)
    replayed = kind == "replayed"
    return RunReference(rank, demo_id, info["episode_id"], info["task"], info["subtask_index"],
                        info["subtask_instruction"], None if replayed else score, score if replayed else None)


def _outcome(run, s: PolicySnapshot) -> tuple[str, str]:
    n = len(s.subtasks)
    note = "" if run.plan_matches is not False else \
        " (this seed's scene differs from the plan: the oracle follows the scene's own subtasks)"
    if s.status == "running":
        return RUNNING, f"running: subtask {min(_current(s) + 1, n)}/{n}{note}"
    if s.status == "done" and s.success:
        return SUCCEEDED, f"success: all {n} subtasks done in {s.step} steps{note}"
    if s.status == "done":
        return FAILED, f"failed: {s.failure or 'time limit'} ({s.step} steps, {s.subtask_index}/{n} subtasks " \
                       f"done){note}"
    if s.status == "error":
        return FAILED, f"failed: {s.error}"
    return STOPPED, f"stopped after {s.step} steps ({s.subtask_index}/{n} subtasks done)"


__all__ = ["run_state"]

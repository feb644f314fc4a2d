"""Pydantic models of the runs API (``backend/api/routers/runs.py``), and ``run_of`` (RunState → RunOut)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, Field

from backend.api.schemas.span import REQUEST_CONFIG, Int
from backend.library.partitions import SEED_MAX
from backend.runtime.runs.manager import MAX_N_CONTEXT
from backend.runtime.runs.state import STATUSES, RunState
from sim.tasks import REGISTRY

TaskName = Literal[tuple(REGISTRY)]
Status = Literal[STATUSES]
MAX_STEPS = 5000


class RunRequest(BaseModel):
    model_config = REQUEST_CONFIG

    instruction: str = Field(min_length=1, max_length=500, examples=["pick up the cube and lift it"],
                             description="free text; one that maps to no known task or library episode is a 422 and "
                                         "nothing runs")
    task: TaskName | None = Field(None, description="the scene (None: the planned task); must agree with the plan")
    seed: Int | None = Field(None, ge=0, le=SEED_MAX,
                             description="the scene's seed (None: the first evaluation seed whose scene fits the plan)")
    n_context: Int = Field(3, ge=0, le=MAX_N_CONTEXT, description="N_e, demos retrieved for each chunk")
    policy: str | None = Field(None, max_length=100,
                               description="a loaded policy's name (GET /api/runs/policies; None: the default)")
    max_steps: Int | None = Field(None, ge=1, le=MAX_STEPS,
                                  description="control steps before the run ends (None: the task's limit)")


class PlanOut(BaseModel):
    task: str | None = Field(description="the planned sim task (None: planned from a library episode)")
    instruction: str
    subtasks: list[str] = Field(description="the ordered subtask instructions")
    source: str = Field(description="'task-family' or 'library-episode'")
    score: float = Field(description="the planner's similarity to what it matched")
    matched: str = Field(description="the family template or the library episode id")
    unresolved: list[str] = Field(description="slots neither the words nor the scene gave (defaults used)")


class ReferenceOut(BaseModel):
    rank: int = Field(description="1 = the closest")
    demo_id: str
    episode_id: str
    task: str
    subtask_index: int
    subtask_instruction: str
    score: float | None = Field(description="retrieval similarity (higher = closer); None for a replayed window")
    distance: float | None = Field(description="nn-replay's distance (lower = closer); None for retrieved demos")
    image_urls: dict[str, str] = Field(description="camera → the library thumbnail of this micro-demo")


class EventOut(BaseModel):
    step: int = Field(description="control step of the switch")
    reason: Literal["start", "subtask-changed", "low-confidence"]
    subtask_index: int
    demo_ids: list[str] = Field(description="the new references, closest first")
    scores: list[float]


class RunOut(BaseModel):
    id: str
    status: Status
    message: str = Field(description="one line for the user (the outcome once ended)")
    instruction: str = Field(description="the operator's text")
    plan: PlanOut
    plan_matches_scene: bool | None = Field(description="the scene's episode has exactly the plan's subtasks")
    task: str
    seed: int | None
    scene_instruction: str = Field(description="the global instruction the policy is given (the scene's own)")
    subtasks: list[str] = Field(description="the subtasks the run follows")
    subtask_index: int = Field(description="the current subtask as the run's subtask tracker sees it: the learned "
                                           "completion detector's estimate unless oracle_subtask (== len(subtasks) "
                                           "once the run has succeeded)")
    subtasks_done: int = Field(description="subtasks the simulator's predicates count as done: the outcome")
    subtask_instruction: str | None
    oracle_subtask: bool = Field(description="the subtask advances by the simulator's predicates (an oracle)")
    policy: str
    policy_description: str
    context: str | None = Field(description="where the references come from (None: the policy takes no context)")
    n_context: int
    step: int
    max_steps: int
    confidence: float | None = Field(description="the latest chunk's confidence (None: the policy gives none)")
    chunk_index: int = Field(description="the latest chunk (-1: none yet)")
    refreshes: int = Field(description="chunks generated again after a low-confidence refresh")
    reference_kind: Literal["retrieved", "audited", "replayed", "none"] = Field(
        description="retrieved: the demos in the policy's prompt; audited: what the retriever picks for the current "
                    "subtask, shown while a policy trained without context runs (not in its prompt); replayed: "
                    "nn-replay's copied window")
    references: list[ReferenceOut]
    events: list[EventOut] = Field(description="every reference switch, in order")
    recording: str | None = Field(description="the run's .rrd file name")
    rrd_ready: bool = Field(description="GET /api/runs/{id}/rrd answers (the run has ended, its log is complete)")
    created: float
    ended: float | None


class RunList(BaseModel):
    runs: list[RunOut] = Field(description="newest first")


class PolicyOut(BaseModel):
    name: str
    description: str
    learned: bool


class RunsStatus(BaseModel):
    ready: bool = Field(description="a run can start now")
    message: str
    policies: list[PolicyOut]
    default: str | None


def image_urls(demo_id: str) -> dict[str, str]:
    from sim.constants import CAMERA_KEYS

    return {c: f"/api/library/items/{demo_id}/images/{c}" for c in CAMERA_KEYS}


def run_of(s: RunState) -> RunOut:
    d = s.to_dict()
    d.pop("frame", None)
    d["plan"] = PlanOut(**d["plan"])
    d["references"] = [ReferenceOut(**r, image_urls=image_urls(r["demo_id"])) for r in d["references"]]
    d["events"] = [EventOut(**e) for e in d["events"]]
    return RunOut(**d)


__all__ = ["EventOut", "PlanOut", "PolicyOut", "ReferenceOut", "RunList", "RunOut", "RunRequest", "RunsStatus",
           "run_of"]

"""Pydantic models of the teleop API (``backend/api/routers/teleop.py``), and ``status_of`` (snapshot → status)."""

from __future__ import annotations

import dataclasses
from typing import Annotated, Literal

from pydantic import BaseModel, Field

from backend.api.schemas.span import REQUEST_CONFIG, Int, SubtaskSpan
from backend.library.partitions import SEED_MAX
from backend.runtime.teleop import TeleopSnapshot
from sim.constants import ARMS

Arm = Literal[ARMS]
Metres = Annotated[float, Field(ge=-10.0, le=10.0)]
QuatPart = Annotated[float, Field(ge=-1e6, le=1e6)]
MAX_LABELS = 1000


class ArmState(BaseModel):
    target: list[float] = Field(description="operator's gripper-site target [m], world frame")
    gripper: list[float] = Field(description="measured gripper-site position [m], world frame")
    grip: float = Field(description="gripper command 0 (closed) .. 1 (open)")
    clamped: bool = Field(description="the target is out of reach; the arm holds at the closest pose")
    distance: float = Field(description="[m] left to the target")


class SavedEpisode(BaseModel):
    episode_id: str
    n_frames: int
    n_demos: int = Field(description="micro-demos added to the library")
    library_demos: int | None = Field(None, description="library total after the add")


class TeleopStatus(BaseModel):
    engaged: bool
    status: str
    task: str | None
    seed: int | None
    recording: bool
    frames: int = Field(description="recorded frames (while recording) or the stopped recording's length")
    ticks_per_s: float
    arms: dict[str, ArmState]
    proposal: list[SubtaskSpan] = Field(description="the segmenter's spans of the stopped, unsaved recording")
    library_demos: int | None
    last_saved: SavedEpisode | None
    message: str


class EngageRequest(BaseModel):
    model_config = REQUEST_CONFIG

    task: str = Field(max_length=200, description="a registered task (GET /api/tasks); another name is a 404")
    seed: Int = Field(0, ge=0, le=SEED_MAX)


class TargetRequest(BaseModel):
    model_config = REQUEST_CONFIG

    arm: Arm
    position: list[Metres] = Field(min_length=3, max_length=3, description="[m], world frame")
    wxyz: list[QuatPart] | None = Field(
        None, min_length=4, max_length=4, json_schema_extra={"not": {"items": {"const": 0}}},
        description="orientation quaternion, any non-zero scale (None: keep the current one)")


class GripperRequest(BaseModel):
    model_config = REQUEST_CONFIG

    arm: Arm
    opening: float = Field(ge=0.0, le=1.0, description="0 (closed) .. 1 (open); a number, not a boolean")


class SaveRequest(BaseModel):
    model_config = REQUEST_CONFIG

    labels: list[Annotated[str, Field(max_length=2000)]] | None = Field(
        None, max_length=MAX_LABELS,
        description="one per proposed span, in order (more labels than spans is a 409); empty: the proposed "
                    "instruction")


def status_of(s: TeleopSnapshot) -> TeleopStatus:
    arms = {arm: ArmState(target=a.target_pos.tolist(), gripper=a.gripper_pos.tolist(), grip=a.grip,
                          clamped=a.clamped, distance=a.distance) for arm, a in s.arms.items()}
    saved = SavedEpisode(**dataclasses.asdict(s.last_saved)) if s.last_saved else None
    return TeleopStatus(
        engaged=s.engaged, status=s.status, task=s.task, seed=s.seed, recording=s.recording, frames=s.frames,
        ticks_per_s=round(s.ticks_per_s, 2), arms=arms, proposal=[SubtaskSpan.of(p) for p in s.proposal],
        library_demos=s.library_demos, last_saved=saved, message=s.message,
    )


__all__ = ["ArmState", "EngageRequest", "GripperRequest", "SaveRequest", "SavedEpisode", "TeleopStatus",
           "TargetRequest", "status_of"]

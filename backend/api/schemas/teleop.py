"""Pydantic models of the teleop API (``backend/api/routers/teleop.py``), and ``status_of`` (snapshot → status)."""

from __future__ import annotations

import dataclasses
from typing import Annotated

from pydantic import BaseModel, Field

from backend.api.schemas.span import SubtaskSpan
from backend.runtime.teleop import TeleopSnapshot

ARM_PATTERN = "^(left|right)$"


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
    task: str
    seed: int = Field(0, ge=0)


class TargetRequest(BaseModel):
    arm: str = Field(pattern=ARM_PATTERN)
    position: list[float] = Field(min_length=3, max_length=3, description="[m], world frame")
    wxyz: list[float] | None = Field(None, min_length=4, max_length=4,
                                     description="orientation quaternion (None: keep the current one)")


class GripperRequest(BaseModel):
    arm: str = Field(pattern=ARM_PATTERN)
    opening: float = Field(ge=0.0, le=1.0)


class SaveRequest(BaseModel):
    labels: list[Annotated[str, Field(max_length=2000)]] | None = Field(
        None, description="one per proposed span; empty: the proposed instruction")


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

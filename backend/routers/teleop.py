"""Teleop API: the same door into ``TeleopSession`` as the viser "Teleoperate" panel.

    GET  /api/teleop                     → TeleopStatus (engaged, recording, frames, per-arm clamp, proposal, library)
    POST /api/teleop/engage              {task, seed}          → TeleopStatus
    POST /api/teleop/disengage                                  → TeleopStatus
    POST /api/teleop/target              {arm, position, wxyz?} → 204 (applied at the next tick)
    POST /api/teleop/gripper             {arm, opening}        → 204
    POST /api/teleop/recording/start                            → TeleopStatus (resets to the engaged seed)
    POST /api/teleop/recording/stop                             → TeleopStatus with the segmenter's proposal
    POST /api/teleop/recording/discard                          → TeleopStatus
    POST /api/teleop/recording/save      {labels?}             → SavedEpisode (micro-demos added to the library)

A command that does not apply now (Save with nothing recorded, Start while a stopped recording waits) is a 409 with
the reason; a bad target is a 422.
"""

from __future__ import annotations

import dataclasses
from concurrent.futures import Future

import numpy as np
from fastapi import APIRouter, HTTPException, Response
from pydantic import BaseModel, Field

from backend.library import LibraryError
from backend.teleop import TeleopError, TeleopSession, TeleopSnapshot, quat_to_matrix

TIMEOUT_S = 120.0  # an engage builds an env (seconds); a save cuts and writes micro-demos


class ArmState(BaseModel):
    target: list[float] = Field(description="operator's gripper-site target [m], world frame")
    gripper: list[float] = Field(description="measured gripper-site position [m], world frame")
    grip: float = Field(description="gripper command 0 (closed) .. 1 (open)")
    clamped: bool = Field(description="the target is out of reach; the arm holds at the closest pose")
    distance: float = Field(description="[m] left to the target")


class Span(BaseModel):
    name: str
    instruction: str
    start: int = Field(description="first frame (inclusive)")
    end: int = Field(description="last frame (exclusive)")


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
    proposal: list[Span] = Field(description="the segmenter's spans of the stopped, unsaved recording")
    library_demos: int | None
    last_saved: SavedEpisode | None
    message: str


class EngageRequest(BaseModel):
    task: str
    seed: int = Field(0, ge=0)


class TargetRequest(BaseModel):
    arm: str = Field(pattern="^(left|right)$")
    position: list[float] = Field(min_length=3, max_length=3, description="[m], world frame")
    wxyz: list[float] | None = Field(None, min_length=4, max_length=4,
                                     description="orientation quaternion (None: keep the current one)")


class GripperRequest(BaseModel):
    arm: str = Field(pattern="^(left|right)$")
    opening: float = Field(ge=0.0, le=1.0)


class SaveRequest(BaseModel):
    labels: list[str] | None = Field(None, description="one per proposed span; empty: the proposed instruction")


def status_of(s: TeleopSnapshot) -> TeleopStatus:
    arms = {arm: ArmState(target=a.target_pos.tolist(), gripper=a.gripper_pos.tolist(), grip=a.grip,
                          clamped=a.clamped, distance=a.distance) for arm, a in s.arms.items()}
    saved = SavedEpisode(**dataclasses.asdict(s.last_saved)) if s.last_saved else None
    return TeleopStatus(
        engaged=s.engaged, status=s.status, task=s.task, seed=s.seed, recording=s.recording, frames=s.frames,
        ticks_per_s=round(s.ticks_per_s, 2), arms=arms,
        proposal=[Span(name=p.name, instruction=p.instruction, start=p.start, end=p.end) for p in s.proposal],
        library_demos=s.library_demos, last_saved=saved, message=s.message,
    )


def create_router(session: TeleopSession) -> APIRouter:
    router = APIRouter(prefix="/api/teleop", tags=["teleop"])

    def wait(fn, *args):
        try:
            fut: Future = fn(*args)
            return fut.result(timeout=TIMEOUT_S)
        except (TeleopError, LibraryError) as e:  # not now / the library cannot take it (e.g. no builder stats)
            raise HTTPException(409, str(e)) from None
        except ValueError as e:
            raise HTTPException(422, str(e)) from None
        except TimeoutError:
            raise HTTPException(504, f"the teleop session did not answer within {TIMEOUT_S:.0f} s") from None

    @router.get("", response_model=TeleopStatus)
    def status() -> TeleopStatus:
        return status_of(session.snapshot())

    @router.post("/engage", response_model=TeleopStatus)
    def engage(req: EngageRequest) -> TeleopStatus:
        from sim.tasks import REGISTRY

        if req.task not in REGISTRY:
            raise HTTPException(404, f"unknown task {req.task!r}; known: {sorted(REGISTRY)}")
        return status_of(wait(session.engage, req.task, req.seed))

    @router.post("/disengage", response_model=TeleopStatus)
    def disengage() -> TeleopStatus:
        return status_of(wait(session.disengage))

    @router.post("/target", status_code=204, response_class=Response)
    def target(req: TargetRequest) -> Response:
        try:
            if req.wxyz is not None and not np.linalg.norm(req.wxyz) > 1e-9:
                raise ValueError("wxyz must be a non-zero quaternion")
            session.set_target(req.arm, req.position, None if req.wxyz is None else quat_to_matrix(req.wxyz))
        except ValueError as e:
            raise HTTPException(422, str(e)) from None
        return Response(status_code=204)

    @router.post("/gripper", status_code=204, response_class=Response)
    def gripper(req: GripperRequest) -> Response:
        session.set_gripper(req.arm, req.opening)
        return Response(status_code=204)

    @router.post("/recording/start", response_model=TeleopStatus)
    def start() -> TeleopStatus:
        wait(session.start_recording)
        return status_of(session.snapshot())

    @router.post("/recording/stop", response_model=TeleopStatus)
    def stop() -> TeleopStatus:
        wait(session.stop_recording)
        return status_of(session.snapshot())

    @router.post("/recording/discard", response_model=TeleopStatus)
    def discard() -> TeleopStatus:
        wait(session.discard)
        return status_of(session.snapshot())

    @router.post("/recording/save", response_model=SavedEpisode)
    def save(req: SaveRequest | None = None) -> SavedEpisode:
        result = wait(session.save, req.labels if req else None)
        return SavedEpisode(**dataclasses.asdict(result))

    return router


__all__ = ["TeleopStatus", "create_router", "status_of"]

"""Teleop API: the same door into ``TeleopSession`` as the viser "Teleoperate" panel (engaging claims the sim).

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

from backend.api.schemas.teleop import (
    EngageRequest, GripperRequest, SavedEpisode, SaveRequest, TargetRequest, TeleopStatus, status_of,
)
from backend.library import LibraryError
from backend.runtime import SessionError, TeleopSession

TIMEOUT_S = 120.0  # an engage builds an env (seconds); a save cuts and writes micro-demos


def create_router(session: TeleopSession) -> APIRouter:
    router = APIRouter(prefix="/api/teleop", tags=["teleop"])

    def wait(fn, *args):
        try:
            fut: Future = fn(*args)
            return fut.result(timeout=TIMEOUT_S)
        except (SessionError, LibraryError) as e:  # not now / the library cannot take it (e.g. no builder stats)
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
        import mink  # here, not at the top: mink imports mujoco, which must come after sim sets MUJOCO_GL

        try:
            rot = None
            if req.wxyz is not None:
                if not np.linalg.norm(req.wxyz) > 1e-9:
                    raise ValueError("wxyz must be a non-zero quaternion")
                rot = mink.SO3(np.asarray(req.wxyz, float)).normalize().as_matrix()
            session.set_target(req.arm, req.position, rot)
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


__all__ = ["create_router"]

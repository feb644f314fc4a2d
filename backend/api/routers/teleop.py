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
the reason; an unknown task a 404; a malformed request a 422; a session that does not answer in 120 s a 504.
"""

from __future__ import annotations

import dataclasses
from concurrent.futures import Future

import numpy as np
from fastapi import APIRouter, HTTPException, Response

from backend.api.errors import unprocessable
from backend.api.responses import errors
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
            raise unprocessable(str(e)) from None
        except TimeoutError:
            raise HTTPException(504, f"the teleop session did not answer within {TIMEOUT_S:.0f} s") from None

    busy = errors(409, 504, e409="Does not apply now (the message says why)")

    @router.get("", response_model=TeleopStatus, operation_id="teleop_status")
    def status() -> TeleopStatus:
        return status_of(session.snapshot())

    @router.post("/engage", response_model=TeleopStatus, operation_id="teleop_engage",
                 responses={**busy, **errors(404, 422, e404="Unknown task")})
    def engage(req: EngageRequest) -> TeleopStatus:
        from sim.tasks import REGISTRY

        if req.task not in REGISTRY:
            raise HTTPException(404, f"unknown task {req.task!r}; known: {sorted(REGISTRY)}")
        return status_of(wait(session.engage, req.task, req.seed))

    @router.post("/disengage", response_model=TeleopStatus, operation_id="teleop_disengage", responses=busy)
    def disengage() -> TeleopStatus:
        return status_of(wait(session.disengage))

    @router.post("/target", status_code=204, response_class=Response, operation_id="teleop_target",
                 responses=errors(422))
    def target(req: TargetRequest) -> Response:
        import mink  # here, not at the top: mink imports mujoco, which must come after sim sets MUJOCO_GL

        try:
            rot = None
            if req.wxyz is not None:
                q = np.asarray(req.wxyz, float)
                scale = np.abs(q).max()
                if not scale > 0:
                    raise ValueError("wxyz must be a non-zero quaternion")
                q = q / scale  # any non-zero scale, however small or large, normalises without under/overflow
                rot = mink.SO3(q / np.linalg.norm(q)).as_matrix()
            session.set_target(req.arm, req.position, rot)
        except ValueError as e:
            raise unprocessable(str(e)) from None
        return Response(status_code=204)

    @router.post("/gripper", status_code=204, response_class=Response, operation_id="teleop_gripper",
                 responses=errors(422))
    def gripper(req: GripperRequest) -> Response:
        try:
            session.set_gripper(req.arm, req.opening)
        except ValueError as e:
            raise unprocessable(str(e)) from None
        return Response(status_code=204)

    @router.post("/recording/start", response_model=TeleopStatus, operation_id="teleop_start_recording",
                 responses=busy)
    def start() -> TeleopStatus:
        wait(session.start_recording)
        return status_of(session.snapshot())

    @router.post("/recording/stop", response_model=TeleopStatus, operation_id="teleop_stop_recording",
                 responses=busy)
    def stop() -> TeleopStatus:
        wait(session.stop_recording)
        return status_of(session.snapshot())

    @router.post("/recording/discard", response_model=TeleopStatus, operation_id="teleop_discard_recording",
                 responses=busy)
    def discard() -> TeleopStatus:
        wait(session.discard)
        return status_of(session.snapshot())

    @router.post("/recording/save", response_model=SavedEpisode, operation_id="teleop_save_recording",
                 responses={**busy, **errors(422)})
    def save(req: SaveRequest | None = None) -> SavedEpisode:
        result = wait(session.save, req.labels if req else None)
        return SavedEpisode(**dataclasses.asdict(result))

    return router


__all__ = ["create_router"]

"""Recordings API: list the ``.rrd`` files, replay one in the rerun web viewer (loopback), stop the replay.

    GET  /api/recordings                 → RecordingList (newest first)
    POST /api/recordings/{name}/replay   → ReplayStatus with the viewer URL (stops the replay before)
    GET  /api/recordings/replay          → ReplayStatus
    POST /api/recordings/replay/stop     → ReplayStatus (not running)
"""

from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter, HTTPException

from backend.api.responses import errors
from backend.api.schemas.recordings import Recording, RecordingList, ReplayStatus
from backend.runtime.recording import ReplayViewer, ReplayViewerError, find_recording, list_recordings


def replay_status(replay: ReplayViewer) -> ReplayStatus:
    if not replay.running:
        return ReplayStatus(running=False)
    return ReplayStatus(running=True, name=replay.path.name if replay.path else None, url=replay.url)


def create_router(directory: str | Path, replay: ReplayViewer) -> APIRouter:
    """Args:
    directory: where the recordings are (read at every request: new runs show up).
    replay: the one viewer the app drives (its owner stops it at shutdown).
    """
    router = APIRouter(prefix="/api/recordings", tags=["recordings"])

    replay_link = {"replay_recording": {"operationId": "replay_recording",
                                        "parameters": {"name": "$response.body#/recordings/0/name"}}}

    @router.get("", response_model=RecordingList, operation_id="list_recordings",
                responses={200: {"links": replay_link}})
    def recordings() -> RecordingList:
        items = [Recording(name=r.name, size_bytes=r.size_bytes, modified=r.modified)
                 for r in list_recordings(directory)]
        return RecordingList(directory=str(directory), recordings=items)

    @router.get("/replay", response_model=ReplayStatus, operation_id="replay_status")
    def status() -> ReplayStatus:
        return replay_status(replay)

    @router.post("/replay/stop", response_model=ReplayStatus, operation_id="stop_replay")
    def stop() -> ReplayStatus:
        replay.stop()
        return replay_status(replay)

    @router.post("/{name}/replay", response_model=ReplayStatus, operation_id="replay_recording",
                 responses=errors(404, 503, e503="The rerun viewer could not start"))
    def start(name: str) -> ReplayStatus:
        try:
            path = find_recording(directory, name)
        except FileNotFoundError as e:
            raise HTTPException(status_code=404, detail=str(e)) from e
        try:
            replay.start(path)
        except ReplayViewerError as e:
            raise HTTPException(status_code=503, detail=str(e)) from e
        return replay_status(replay)

    return router


__all__ = ["create_router", "replay_status"]

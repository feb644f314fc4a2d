"""Runs API: start a rollout from a free-text instruction, follow it, stop it, fetch its rerun log — the same runs
the viser Instruct panel shows (both are clients of one ``backend.runtime.runs.RunManager``).

    GET  /api/runs/policies          → RunsStatus (ready?, the loaded policies, the default)
    POST /api/runs                   {instruction, task?, seed?, n_context?, policy?, max_steps?} → 201 RunOut
    GET  /api/runs                   → RunList (newest first)
    GET  /api/runs/{run_id}          → RunOut (status, step, subtask, plan, confidence, references, events)
    POST /api/runs/{run_id}/stop     → RunOut (once it has ended, or still "running" if it did not stop in 10 s)
    GET  /api/runs/{run_id}/rrd      → the run's .rrd (409 until the run has ended and its log is complete)
    WS   /api/runs/{run_id}/ws       → RunOut JSON at every change (~5 Hz at most) until the run ends

Errors: 422 an instruction that maps to no known task or library episode (the message says what the planner knows;
nothing runs), a bad argument, a policy that is not loaded, a scene that disagrees with the plan; 409 no policy to
serve (still loading, or the library holds no micro-demos); 404 an unknown run.
"""

from __future__ import annotations

import asyncio

from fastapi import APIRouter, HTTPException, WebSocket, WebSocketDisconnect
from fastapi.responses import FileResponse

from backend.api.errors import unprocessable
from backend.api.responses import errors
from backend.api.schemas.runs import PolicyOut, RunList, RunOut, RunRequest, RunsStatus, run_of
from backend.runtime.runs.errors import RunNotFound, RunsUnavailable
from backend.runtime.runs.manager import RunManager

PREFIX = "/api/runs"
WS_PERIOD_S = 0.2
RRD_MEDIA_TYPE = "application/x-rerun"


def create_router(manager: RunManager) -> APIRouter:
    router = APIRouter(prefix=PREFIX, tags=["runs"])
    not_found = errors(404, e404="No run with this id")
    run_links = {op: {"operationId": op, "parameters": {"run_id": "$response.body#/id"}}
                 for op in ("get_run", "stop_run", "get_run_rrd")}

    def get(run_id: str):
        try:
            return manager.get(run_id)
        except RunNotFound as e:
            raise HTTPException(404, str(e)) from None

    @router.get("/policies", response_model=RunsStatus, operation_id="run_policies")
    def policies() -> RunsStatus:
        s = manager.status()
        return RunsStatus(ready=s["ready"], message=s["message"], policies=[PolicyOut(**p) for p in s["policies"]],
                          default=s["default"])

    @router.post("", status_code=201, response_model=RunOut, operation_id="create_run",
                 responses={201: {"links": run_links},
                            **errors(409, 422, e409="No policy can be served now (loading, or no library)",
                                     e422="The instruction maps to no known task or library episode (nothing "
                                          "runs), or a bad argument")})
    def create(req: RunRequest) -> RunOut:
        try:
            state = manager.start(req.instruction, task=req.task, seed=req.seed, n_context=req.n_context,
                                  policy=req.policy, max_steps=req.max_steps, load_timeout=30.0)
        except RunsUnavailable as e:
            raise HTTPException(409, str(e)) from None
        except ValueError as e:  # the planner's UnknownInstructionError is one
            raise unprocessable(str(e), ("body", "instruction") if type(e) is not ValueError else ("body",)) \
                from None
        return run_of(state)

    @router.get("", response_model=RunList, operation_id="list_runs",
                responses={200: {"links": {"get_run": {"operationId": "get_run",
                                                       "parameters": {"run_id": "$response.body#/runs/0/id"}}}}})
    def list_runs() -> RunList:
        return RunList(runs=[run_of(s) for s in manager.list()])

    @router.get("/{run_id}", response_model=RunOut, operation_id="get_run", responses=not_found)
    def get_run(run_id: str) -> RunOut:
        return run_of(get(run_id))

    @router.post("/{run_id}/stop", response_model=RunOut, operation_id="stop_run", responses=not_found)
    def stop(run_id: str) -> RunOut:
        try:
            return run_of(manager.stop(run_id))
        except RunNotFound as e:
            raise HTTPException(404, str(e)) from None

    @router.get("/{run_id}/rrd", response_class=FileResponse, operation_id="get_run_rrd",
                responses={200: {"content": {RRD_MEDIA_TYPE: {}}, "description": "The run's rerun recording"},
                           **errors(404, 409, e404="No run with this id",
                                    e409="The run exists but its log is not complete (it is written when the run "
                                         "ends), or the run was not recorded")})
    def rrd(run_id: str) -> FileResponse:
        state = get(run_id)
        path = manager.recording(run_id)
        if path is None:  # the run is there, its log is not (yet): a state of the run, not a missing resource
            ended = state.status not in ("queued", "running")
            raise HTTPException(409, f"run {run_id!r} " + ("was not recorded" if ended else
                                "has no complete rerun log yet (it is written when the run ends)"))
        return FileResponse(path, media_type=RRD_MEDIA_TYPE, filename=path.name)

    @router.websocket("/{run_id}/ws")
    async def follow(ws: WebSocket, run_id: str) -> None:
        await ws.accept()
        try:
            state = manager.get(run_id)
        except RunNotFound as e:
            await ws.close(code=4404, reason=str(e)[:120])
            return
        last = None
        try:
            while True:
                state = manager.get(run_id)
                key = (state.status, state.frame, state.ended)
                if key != last:
                    await ws.send_text(run_of(state).model_dump_json())
                    last = key
                if not state.active:
                    break
                await asyncio.sleep(WS_PERIOD_S)
            await ws.close()
        except (WebSocketDisconnect, RunNotFound):
            return

    return router


__all__ = ["create_router"]

"""Library API: browse, add, relabel, delete and export micro-demonstrations and their episodes.

    GET    /api/library/items?task=&subtask=&partition=&source=&episode_id=&offset=&limit=   → DemoPage (no images)
    GET    /api/library/items/{demo_id}?images=false             → DemoDetail (base64 thumbnails, arrays)
    GET    /api/library/items/{demo_id}/images/{camera}?full=false → image/jpeg (thumbnail, or the full image)
    GET    /api/library/episodes?task=&partition=&source=&offset=&limit=                     → EpisodePage
    GET    /api/library/episodes/{episode_id}                    → EpisodeInfo
    POST   /api/library/episodes        EpisodeIn               → 201 AddEpisodeResponse (atomic: all demos or none)
    PATCH  /api/library/episodes/{episode_id}   RelabelRequest   → EpisodeInfo
    DELETE /api/library/episodes/{episode_id}                    → DeleteResponse
    GET    /api/library/stats                                    → LibraryStats
    GET    /api/library/history?limit=                           → HistoryList (the commit log, newest first)

Exports (``POST /api/library/export`` …) are in ``exports.py``. Errors (``backend/api/errors.py``): 404 unknown ids,
409 an episode id that exists, 422 malformed payloads (``detail`` the documented array, ``message`` one line), 503
when micro-demos cannot be cut (no training statistics in the library yet). Demo ids contain slashes
(``<episode>/<subtask>/<start>``); they may be sent as they are or percent-encoded.
"""

from __future__ import annotations

import base64
from typing import Callable

from fastapi import APIRouter, HTTPException, Path, Query, Response
from starlette.concurrency import run_in_threadpool

from backend.api.errors import unprocessable
from backend.api.read_cache import ReadCache
from backend.api.responses import errors
from backend.api.schemas.library import (
    AddEpisodeResponse, DeleteResponse, DemoDetail, DemoPage, DemoSummary, EpisodeIn, EpisodeInfo, EpisodePage,
    CAMERA_RE, HistoryEntry, HistoryList, LibraryStats, Partition, RelabelRequest, Source,
)
from backend.api.schemas.span import SubtaskSpan
from backend.library import BuilderUnavailable, DuplicateEpisode, InvalidEpisode, Library, NotFound
from backend.library.schema import EpisodeData, MicroDemo

PREFIX = "/api/library"
MAX_LIMIT = 500


def _b64(data: bytes) -> str:
    return base64.b64encode(data).decode("ascii")


def _episode_info(row: dict) -> EpisodeInfo:
    info = {k: v for k, v in row.items() if k in EpisodeInfo.model_fields}
    return EpisodeInfo(**{**info, "subtasks": [SubtaskSpan.of(s) for s in row["subtasks"] or []]})


def _links(pointer: str, *operations: str) -> dict:
    """OpenAPI links from a response field (a JSON pointer) to the ``episode_id`` of other operations."""
    return {op: {"operationId": op, "parameters": {"episode_id": f"$response.body#{pointer}"}} for op in operations}


EPISODE_OPS = ("get_episode", "relabel_episode", "delete_episode")
DEMO_ID = Path(description="'<episode_id>/<subtask_index>/<start>', slashes as they are or percent-encoded",
               examples=["SingleArmGrasp-expert-000000/0/0"])


def create_router(get_library: Callable[[], Library],
                  to_microdemos: Callable[[EpisodeData], list[MicroDemo]] | None = None) -> APIRouter:
    """Args:
    get_library: returns the ``Library`` to serve (e.g. a ``backend.library.LibraryProvider``).
    to_microdemos: cuts an added episode into micro-demos; None: ``backend.library.default_to_microdemos`` (the
        ``MicroDemoBuilder`` with the training split's statistics from the library's data directory).
    """
    router = APIRouter(prefix=PREFIX, tags=["library"])
    cache = ReadCache()  # reads are pure functions of the committed state: answered once per state

    def not_found(e: Exception) -> HTTPException:
        return HTTPException(status_code=404, detail=str(e))

    async def cached(key: tuple, build, headers: dict | None = None) -> Response:
        """A read route's answer: from the cache in the event loop, else ``build(lib)`` in a worker thread."""
        lib = get_library()
        seq = lib.snapshot().seq  # a stat of the commit log unless a commit just happened
        hit = cache.lookup(seq, key)
        if hit is not None:
            return hit
        value, media = await run_in_threadpool(build, lib)
        return cache.store(seq, key, value, media, headers)

    demo_links = {op: {"operationId": op, "parameters": {"demo_id": "$response.body#/items/0/demo_id"}}
                  for op in ("get_demo", "retrieval_query")}  # retrieval_query: routers/retrieval.py

    @router.get("/items", response_model=DemoPage, operation_id="list_demos",
                responses={200: {"links": demo_links}})
    async def items(task: str | None = None, subtask: str | None = None, partition: Partition | None = None,
              source: Source | None = None, episode_id: str | None = None,
              offset: int = Query(0, ge=0, le=10_000_000), limit: int = Query(50, ge=1, le=MAX_LIMIT)) -> DemoPage:
        def build(lib):
            rows, total = lib.list_demos(task=task, subtask=subtask, partition=partition, source=source,
                                         episode_id=episode_id, offset=offset, limit=limit)
            return DemoPage(items=[DemoSummary(**r) for r in rows], total=total, offset=offset, limit=limit), "json"

        return await cached(("items", task, subtask, partition, source, episode_id, offset, limit), build)

    @router.get("/items/{demo_id:path}/images/{camera}", response_class=Response, operation_id="get_demo_image",
                responses={200: {"content": {"image/jpeg": {"schema": {"type": "string", "format": "binary"}}}},
                           **errors(404)})
    async def item_image(demo_id: str = DEMO_ID, camera: str = Path(pattern=CAMERA_RE),
                         full: bool = False) -> Response:
        def build(lib):
            try:
                return lib.image(demo_id, camera, full=full), "image/jpeg"
            except NotFound as e:
                raise not_found(e) from e

        return await cached(("image", demo_id, camera, full), build, {"Cache-Control": "max-age=60"})

    image_links = {"get_demo_image": {"operationId": "get_demo_image", "parameters": {
        "demo_id": "$response.body#/demo_id", "camera": "$response.body#/cameras/0"}}}

    @router.get("/items/{demo_id:path}", response_model=DemoDetail, operation_id="get_demo",
                responses={200: {"links": image_links}, **errors(404)})
    async def item(demo_id: str = DEMO_ID, images: bool = False) -> DemoDetail:
        def build(lib):
            try:
                d = lib.get_demo(demo_id, images=images)
            except NotFound as e:
                raise not_found(e) from e
            return DemoDetail(
                **{k: v for k, v in d.items() if k in DemoSummary.model_fields},
                proprio=d["proprio"].tolist(), actions=d["actions"].tolist(), waypoints=d["waypoints"].tolist(),
                thumbnails={cam: _b64(j) for cam, j in d["thumbnails"].items()}, cameras=sorted(d["thumbnails"]),
                image_urls={cam: f"{PREFIX}/items/{demo_id}/images/{cam}" for cam in d["thumbnails"]},
                images={cam: _b64(j) for cam, j in d["images"].items()} if images else None,
            ), "json"

        return await cached(("item", demo_id, images), build)

    @router.get("/episodes", response_model=EpisodePage, operation_id="list_episodes",
                responses={200: {"links": _links("/items/0/episode_id", *EPISODE_OPS)}})
    async def episodes(task: str | None = None, partition: Partition | None = None, source: Source | None = None,
                 offset: int = Query(0, ge=0, le=10_000_000),
                 limit: int = Query(50, ge=1, le=MAX_LIMIT)) -> EpisodePage:
        def build(lib):
            rows, total = lib.list_episodes(task=task, partition=partition, source=source, offset=offset,
                                            limit=limit)
            page = EpisodePage(items=[_episode_info(r) for r in rows], total=total, offset=offset, limit=limit)
            return page, "json"

        return await cached(("episodes", task, partition, source, offset, limit), build)

    @router.get("/episodes/{episode_id}", response_model=EpisodeInfo, operation_id="get_episode",
                responses=errors(404))
    async def episode(episode_id: str) -> EpisodeInfo:
        def build(lib):
            try:
                return _episode_info(lib.get_episode(episode_id)), "json"
            except NotFound as e:
                raise not_found(e) from e

        return await cached(("episode", episode_id), build)

    @router.post("/episodes", response_model=AddEpisodeResponse, status_code=201, operation_id="add_episode",
                 responses={201: {"links": _links("/episode_id", *EPISODE_OPS)},
                            **errors(409, 422, 503, e409="An episode with this id is in the library",
                                     e503="No training statistics yet: micro-demos cannot be cut")})
    def add_episode(payload: EpisodeIn) -> AddEpisodeResponse:
        ep = payload.to_episode()
        try:
            res = get_library().add_episode(ep, to_microdemos=to_microdemos)
        except DuplicateEpisode as e:
            raise HTTPException(status_code=409, detail=str(e)) from e
        except BuilderUnavailable as e:
            raise HTTPException(status_code=503, detail=str(e)) from e
        except (InvalidEpisode, ValueError) as e:
            raise unprocessable(str(e)) from e
        return AddEpisodeResponse(episode_id=res.episode_id, n_demos=res.n_demos, version=res.seq,
                                  dataset_path=res.dataset_path)

    @router.patch("/episodes/{episode_id}", response_model=EpisodeInfo, operation_id="relabel_episode",
                  responses=errors(404, 422))
    def relabel(episode_id: str, req: RelabelRequest) -> EpisodeInfo:
        changes = {s.index: {k: v for k, v in (("name", s.name), ("instruction", s.instruction)) if v is not None}
                   for s in req.subtasks}
        try:
            row = get_library().relabel(episode_id, changes, instruction=req.instruction)
        except NotFound as e:
            raise not_found(e) from e
        except InvalidEpisode as e:
            raise unprocessable(str(e)) from e
        return _episode_info(row)

    @router.delete("/episodes/{episode_id}", response_model=DeleteResponse, operation_id="delete_episode",
                   responses=errors(404))
    def delete(episode_id: str) -> DeleteResponse:
        lib = get_library()
        try:
            n = lib.delete_episode(episode_id)
        except NotFound as e:
            raise not_found(e) from e
        return DeleteResponse(episode_id=episode_id, n_demos=n, version=lib.history(limit=1)[0]["seq"])

    @router.get("/stats", response_model=LibraryStats, operation_id="library_stats")
    async def stats() -> LibraryStats:
        return await cached(("stats",), lambda lib: (LibraryStats(**lib.stats()), "json"))

    @router.get("/history", response_model=HistoryList, operation_id="library_history")
    async def history(limit: int = Query(100, ge=1, le=10_000)) -> HistoryList:
        return await cached(("history", limit), lambda lib: (
            HistoryList(entries=[HistoryEntry(**h) for h in lib.history(limit=limit)]), "json"))

    return router


__all__ = ["create_router"]

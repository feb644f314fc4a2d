"""Exports API: the library's episodes as LeRobot v3 datasets under ``<data dir>/exports``, within a quota.

    POST   /api/library/export           ExportRequest  → ExportResponse (a LeRobot v3 dataset)
    GET    /api/library/exports                         → ExportList (name, size, newest first) and the quota
    DELETE /api/library/exports/{name}                  → ExportInfo (what was removed)

Repeated calls cannot fill the disk: past ``ExportQuota.max_exports`` datasets or ``max_bytes`` under the exports
folder a new export is a 409 that says so (delete old ones first). Exports run one at a time. Errors: 404 no such
export or no episodes to export, 409 a name in use or the quota reached, 422 malformed requests.
"""

from __future__ import annotations

import shutil
import threading
from dataclasses import dataclass
from datetime import datetime, timezone
from typing import Callable

from fastapi import APIRouter, HTTPException, Path as PathParam
from pydantic import BaseModel, Field

from backend.api.responses import errors
from backend.api.schemas.library import EXPORT_NAME_RE, ExportRequest, ExportResponse
from backend.library import Library, NotFound
from backend.library.config import EXPORTS_DIR
from backend.library.query import disk_usage

PREFIX = "/api/library"


@dataclass(frozen=True)
class ExportQuota:
    """Args:
    max_exports: datasets kept under ``<data dir>/exports`` at most (a new one past it is refused).
    max_bytes: their total size at most; the check is made before an export starts, so the last one may overshoot
        by its own size.
    """

    max_exports: int = 20
    max_bytes: int = 8 * 1024**3

    def __post_init__(self):
        if self.max_exports < 1 or self.max_bytes < 1:
            raise ValueError(f"export quota must be positive, got {self.max_exports} exports, {self.max_bytes} bytes")


class ExportInfo(BaseModel):
    name: str
    size_bytes: int
    modified: float = Field(description="[s since the epoch]")


class ExportList(BaseModel):
    exports: list[ExportInfo] = Field(description="newest first")
    total_bytes: int
    max_exports: int
    max_bytes: int


def create_router(get_library: Callable[[], Library], quota: ExportQuota | None = None) -> APIRouter:
    """Args:
    get_library: returns the ``Library`` whose episodes are exported.
    quota: the exports folder's limits (None: ``ExportQuota()``).
    """
    quota = quota or ExportQuota()
    router = APIRouter(prefix=PREFIX, tags=["library"])
    lock = threading.Lock()  # one export at a time: two cannot both pass the quota check

    def exports() -> list[ExportInfo]:
        root = get_library().data_dir / EXPORTS_DIR
        if not root.is_dir():
            return []
        out = [ExportInfo(name=p.name, size_bytes=disk_usage(p), modified=p.stat().st_mtime)
               for p in root.iterdir() if p.is_dir() and not p.name.startswith(".")]
        return sorted(out, key=lambda e: -e.modified)

    @router.post("/export", response_model=ExportResponse, operation_id="export_library",
                 responses=errors(404, 409, 422, e404="No episodes match, or one's frames were not kept",
                                  e409="The name is in use, the export quota is reached, or the episodes cannot "
                                       "form one dataset (no camera images, different cameras)"))
    def export(req: ExportRequest) -> ExportResponse:
        lib = get_library()
        with lock:
            kept = exports()
            used = sum(e.size_bytes for e in kept)
            if len(kept) >= quota.max_exports or used >= quota.max_bytes:
                raise HTTPException(409, f"export quota reached: {len(kept)} exports, {used} bytes (at most "
                                         f"{quota.max_exports} exports, {quota.max_bytes} bytes); delete old ones "
                                         "with DELETE /api/library/exports/{name}")
            name = req.name or "library-" + datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%S%fZ")
            out = lib.data_dir / EXPORTS_DIR / name
            if out.exists():
                raise HTTPException(409, f"export {name!r} exists already")
            try:
                path, ids = lib.export_lerobot(out, episode_ids=req.episode_ids, partition=req.partition,
                                               task=req.task)
            except NotFound as e:
                raise HTTPException(404, str(e)) from e
            except ValueError as e:  # e.g. an episode without camera images, or cameras that differ between them
                raise HTTPException(409, f"these episodes cannot form one LeRobot v3 dataset: {e}") from e
        return ExportResponse(path=str(path.resolve()), n_episodes=len(ids), episode_ids=ids)

    @router.get("/exports", response_model=ExportList, operation_id="list_exports")
    def list_exports() -> ExportList:
        kept = exports()
        return ExportList(exports=kept, total_bytes=sum(e.size_bytes for e in kept), max_exports=quota.max_exports,
                          max_bytes=quota.max_bytes)

    @router.delete("/exports/{name}", response_model=ExportInfo, operation_id="delete_export",
                   responses=errors(404))
    def delete_export(name: str = PathParam(pattern=EXPORT_NAME_RE)) -> ExportInfo:
        with lock:
            found = [e for e in exports() if e.name == name]
            if not found:
                raise HTTPException(404, f"no export {name!r}")
            shutil.rmtree(get_library().data_dir / EXPORTS_DIR / name)
        return found[0]

    return router


__all__ = ["ExportInfo", "ExportList", "ExportQuota", "create_router"]

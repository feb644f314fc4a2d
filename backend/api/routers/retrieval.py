"""Retrieval audit API: a library item's top-K references and the embedding map of the library.

    GET /api/retrieval/query?demo_id=…&k=5   → RetrievalResult (cosine score, offline DTW cost, thumbnail URLs)
    GET /api/retrieval/map                   → EmbeddingMap (2D PCA of every library vector; cached per version)

Errors: 404 an unknown ``demo_id``; 422 a bad ``k`` (1..50) or a missing ``demo_id``; 409 (the server's state cannot
answer yet, the message says which and what to run) the library holds no vectors (``icivla retriever index``), or no
retriever is loaded and the query item has no stored vector (``icivla retriever train``, ``serve --retriever``). No
5xx: a missing retriever is a state of the workbench, not a failure of the server.
"""

from __future__ import annotations

from fastapi import APIRouter, HTTPException, Query

from backend.api.responses import errors
from backend.api.schemas.retrieval import EmbeddingMap, MapPoint, QueryItem, Reference, RetrievalResult
from backend.library import NotFound
from backend.runtime.retrieval import NoVectors, RetrievalService, RetrievalUnavailable
from sim.constants import CAMERA_KEYS

PREFIX = "/api/retrieval"
MAX_K = 50


def create_router(service: RetrievalService) -> APIRouter:
    """Args:
    service: the workbench's ``RetrievalService`` (the loaded retriever, or none, and the shared library).
    """
    router = APIRouter(prefix=PREFIX, tags=["retrieval"])

    def refused(e: Exception) -> HTTPException:
        return HTTPException(status_code=404 if isinstance(e, NotFound) else 409, detail=str(e))

    @router.get("/query", response_model=RetrievalResult, operation_id="retrieval_query",
                responses=errors(404, 409, 422, e404="No micro-demo with this id",
                                 e409="No retriever is loaded and the query item has no stored vector, or the "
                                      "library holds no retriever vectors yet (the message says what to run)"))
    def query(demo_id: str = Query(..., min_length=1, max_length=512,
                                   description="the query micro-demo, '<episode_id>/<subtask_index>/<start>' (any "
                                               "partition)", examples=["SingleArmGrasp-expert-000000/0/0"]),
              k: int = Query(5, ge=1, le=MAX_K, description="how many references")) -> RetrievalResult:
        try:
            res = service.query(demo_id, k)
        except (NotFound, NoVectors, RetrievalUnavailable) as e:
            raise refused(e) from e
        refs = [Reference(**r, image_urls={c: f"/api/library/items/{r['demo_id']}/images/{c}" for c in CAMERA_KEYS})
                for r in res["references"]]
        return RetrievalResult(query=QueryItem(**res["query"]), references=refs, version=res["version"])

    @router.get("/map", response_model=EmbeddingMap, operation_id="retrieval_map",
                responses=errors(409, e409="The library holds no retriever vectors yet (run `icivla retriever "
                                           "index`, or load a retriever)"))
    def embedding_map() -> EmbeddingMap:
        try:
            m = service.map()
        except (NoVectors, RetrievalUnavailable) as e:
            raise refused(e) from e
        return EmbeddingMap(version=m["version"], explained=m["explained"],
                            points=[MapPoint(**p) for p in m["points"]])

    return router


__all__ = ["create_router"]

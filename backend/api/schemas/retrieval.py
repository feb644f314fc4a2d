"""Pydantic response models of the retrieval audit API (``backend/api/routers/retrieval.py``)."""

from __future__ import annotations

from pydantic import BaseModel, Field


class QueryItem(BaseModel):
    demo_id: str
    episode_id: str
    task: str
    partition: str
    global_instruction: str
    subtask_name: str
    subtask_instruction: str
    subtask_index: int
    start: int
    phase: float = Field(description="position of the window within its subtask, 0..1")


class Reference(BaseModel):
    demo_id: str
    episode_id: str
    task: str
    global_instruction: str
    subtask_name: str
    subtask_instruction: str
    subtask_index: int
    start: int
    phase: float
    score: float = Field(description="cosine similarity of the retriever embeddings, -1..1 (higher is closer)")
    dtw: float | None = Field(None, description="DTW cost between the query's recorded future waypoints and this "
                                                "reference's (the paper's mean two-arm Euclidean local cost); "
                                                "None when the query has no recorded future")
    offline: bool = Field(description="true: ``dtw`` uses the query's recorded future, which a live query lacks "
                                      "(an audit figure, never used for ranking)")
    image_urls: dict[str, str] = Field(default_factory=dict, description="camera → thumbnail URL")


class RetrievalResult(BaseModel):
    query: QueryItem
    references: list[Reference]
    version: int = Field(description="the library's committed version the answer was computed at")


class MapPoint(BaseModel):
    demo_id: str
    x: float
    y: float
    task: str
    subtask: str
    phase: float


class EmbeddingMap(BaseModel):
    version: int = Field(description="the library's committed version the projection was computed at")
    method: str = "pca"
    explained: list[float] = Field(description="share of the vectors' variance along x and y")
    points: list[MapPoint]

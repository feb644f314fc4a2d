"""Pydantic models of the recordings API (``backend/api/routers/recordings.py``)."""

from __future__ import annotations

from pydantic import BaseModel, Field


class Recording(BaseModel):
    name: str = Field(description="file name, the id used by the replay endpoint")
    size_bytes: int
    modified: float = Field(description="modification time [s since the epoch]")


class RecordingList(BaseModel):
    directory: str
    recordings: list[Recording]


class ReplayStatus(BaseModel):
    running: bool
    name: str | None = Field(None, description="the recording being served")
    url: str | None = Field(None, description="the rerun web viewer page, on 127.0.0.1")


__all__ = ["Recording", "RecordingList", "ReplayStatus"]

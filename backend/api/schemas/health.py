"""Pydantic response models of the health and tasks APIs."""

from __future__ import annotations

from pydantic import BaseModel, Field


class Health(BaseModel):
    """Liveness and server metadata (in the spirit of openpi's policy-server metadata)."""

    status: str = Field("ok", description="'ok' while the server is serving")
    name: str = "icivla"
    version: str
    uptime_s: float = Field(description="seconds since the app was created")
    metadata: dict[str, str | int | float | None] = Field(default_factory=dict)


class TaskInfo(BaseModel):
    name: str
    description: str
    max_steps: int = Field(description="episode length in 50 Hz control steps")


class TaskList(BaseModel):
    tasks: list[TaskInfo]


__all__ = ["Health", "TaskInfo", "TaskList"]

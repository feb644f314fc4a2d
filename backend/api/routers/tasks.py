"""Tasks API: the task registry.

    GET /api/tasks   → TaskList (name, description, episode length of every registered task)
"""

from __future__ import annotations

from fastapi import APIRouter

from backend.api.schemas.health import TaskInfo, TaskList


def task_infos() -> list[TaskInfo]:
    from sim.tasks import REGISTRY

    return [
        TaskInfo(name=name, description=cls.description, max_steps=cls.max_steps) for name, cls in REGISTRY.items()
    ]


def create_router() -> APIRouter:
    router = APIRouter(prefix="/api/tasks", tags=["tasks"])

    @router.get("", response_model=TaskList, operation_id="list_tasks")
    def tasks() -> TaskList:
        return TaskList(tasks=task_infos())

    return router


__all__ = ["create_router", "task_infos"]

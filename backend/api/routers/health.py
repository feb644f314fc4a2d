"""Health API: liveness and server metadata (in the spirit of openpi's policy-server metadata).

    GET /healthz   → Health (version, uptime, the viser URL, the number of tasks, the control rate)
"""

from __future__ import annotations

import time

from fastapi import APIRouter

from backend.api.routers.tasks import task_infos
from backend.api.schemas.health import Health
from sim.constants import CONTROL_HZ


def create_router(version: str, viser_url: str | None = None) -> APIRouter:
    """Args:
    version: the package version reported.
    viser_url: where the viser UI is served (None: not served).
    """
    router = APIRouter(tags=["health"])
    started = time.monotonic()

    @router.get("/healthz", response_model=Health, operation_id="healthz")
    async def healthz() -> Health:  # no I/O: answered in the event loop, no thread hop
        return Health(
            version=version, uptime_s=round(time.monotonic() - started, 3),
            metadata={"viser_url": viser_url, "n_tasks": len(task_infos()), "control_hz": CONTROL_HZ},
        )

    return router


__all__ = ["create_router"]

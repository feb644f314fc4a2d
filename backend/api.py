"""FastAPI app: health, the task registry, and the landing page (``frontend_assets/``)."""

from __future__ import annotations

import html
import time
from importlib import metadata
from pathlib import Path

from fastapi import FastAPI
from fastapi.responses import HTMLResponse
from fastapi.staticfiles import StaticFiles

from backend.schemas import Health, TaskInfo, TaskList

ASSETS = Path(__file__).resolve().parents[1] / "frontend_assets"


def package_version() -> str:
    try:
        return metadata.version("icivla")
    except metadata.PackageNotFoundError:
        return "0.0.0+unknown"


def task_infos() -> list[TaskInfo]:
    from sim.tasks import REGISTRY

    return [
        TaskInfo(name=name, description=cls.description, max_steps=cls.max_steps) for name, cls in REGISTRY.items()
    ]


def create_app(viser_url: str | None = None) -> FastAPI:
    """Args:
    viser_url: where the viser UI is served (linked from the landing page and reported by /healthz).
    """
    started = time.monotonic()
    version = package_version()
    app = FastAPI(title="ICI-VLA workbench", version=version)
    app.mount("/static", StaticFiles(directory=ASSETS), name="static")

    @app.get("/healthz", response_model=Health)
    def healthz() -> Health:
        return Health(
            version=version, uptime_s=round(time.monotonic() - started, 3),
            metadata={"viser_url": viser_url, "n_tasks": len(task_infos()), "control_hz": 50},
        )

    @app.get("/api/tasks", response_model=TaskList)
    def tasks() -> TaskList:
        return TaskList(tasks=task_infos())

    @app.get("/", response_class=HTMLResponse)
    def index() -> HTMLResponse:
        page = (ASSETS / "index.html").read_text(encoding="utf-8")
        link = viser_url or ""
        page = page.replace("{{VISER_URL}}", html.escape(link, quote=True)).replace("{{VERSION}}", version)
        return HTMLResponse(page)

    return app

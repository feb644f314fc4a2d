"""FastAPI app: health, the task registry, recordings (``backend/routers/recordings.py``) and the landing page."""

from __future__ import annotations

import html
import time
from importlib import metadata
from pathlib import Path

from fastapi import FastAPI
from fastapi.responses import HTMLResponse
from fastapi.staticfiles import StaticFiles

from backend.recording import ReplayViewer
from backend.recording import recordings_dir as default_recordings_dir
from backend.routers.library import LibraryProvider, install_error_handlers
from backend.routers.library import create_router as create_library_router
from backend.routers.recordings import create_router as create_recordings_router
from backend.routers.teleop import create_router as create_teleop_router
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


def create_app(viser_url: str | None = None, recordings_dir: str | Path | None = None, replay=None, *,
               library=None, data_dir: str | Path | None = None, to_microdemos=None, teleop=None) -> FastAPI:
    """Args:
    viser_url: where the viser UI is served (linked from the landing page and reported by /healthz).
    recordings_dir: where the ``.rrd`` recordings are (None: ``backend.recording.recordings_dir()``).
    replay: the ``ReplayViewer`` the recordings endpoints drive (None: a new one, stopped at exit).
    library: the ``backend.library.store.Library`` served under /api/library (None: opened on first use in
        ``data_dir``, default ``$ICIVLA_DATA_DIR`` or ./data).
    to_microdemos: cuts episodes added through the API into micro-demos (None: ``store.default_to_microdemos``).
    teleop: a ``backend.teleop_session.TeleopSession`` served under /api/teleop (None: no teleop endpoints).
    """
    started = time.monotonic()
    version = package_version()
    app = FastAPI(title="ICI-VLA workbench", version=version)
    app.mount("/static", StaticFiles(directory=ASSETS), name="static")
    app.include_router(create_recordings_router(recordings_dir or default_recordings_dir(), replay or ReplayViewer()))
    install_error_handlers(app)  # 422s carry a one-line message and do not echo large payloads
    app.include_router(create_library_router(LibraryProvider(library, data_dir), to_microdemos))
    if teleop is not None:
        app.include_router(create_teleop_router(teleop))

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

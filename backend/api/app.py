"""The FastAPI app factory: health, tasks, library, retrieval, recordings and teleop routers, the static files and
the landing page.

    app = create_app(viser_url="http://127.0.0.1:8080/", library=provider, teleop=teleop_session)
"""

from __future__ import annotations

import html
from importlib import metadata, resources
from pathlib import Path

from fastapi import FastAPI
from fastapi.responses import HTMLResponse
from fastapi.staticfiles import StaticFiles

from backend.api.errors import install_error_handlers
from backend.api.routers.health import create_router as health_router
from backend.api.routers.library import create_router as library_router
from backend.api.routers.recordings import create_router as recordings_router
from backend.api.routers.retrieval import create_router as retrieval_router
from backend.api.routers.tasks import create_router as tasks_router
from backend.api.routers.teleop import create_router as teleop_router
from backend.library.provider import LibraryProvider
from backend.runtime.recording import ReplayViewer
from backend.runtime.recording import recordings_dir as default_recordings_dir
from backend.runtime.retrieval import RetrievalService

ASSETS_PACKAGE = "frontend_assets"  # the top-level data package shipped in the wheel (landing page, styles)


def assets_dir() -> Path:
    """Where the installed (or checked-out) ``frontend_assets`` package lies on disk."""
    return Path(str(resources.files(ASSETS_PACKAGE)))


def package_version() -> str:
    try:
        return metadata.version("icivla")
    except metadata.PackageNotFoundError:
        return "0.0.0+unknown"


def create_app(viser_url: str | None = None, recordings_dir: str | Path | None = None, replay=None, *,
               library=None, data_dir: str | Path | None = None, to_microdemos=None, teleop=None,
               retrieval: RetrievalService | None = None) -> FastAPI:
    """Args:
    viser_url: where the viser UI is served (linked from the landing page and reported by /healthz).
    recordings_dir: where the ``.rrd`` recordings are (None: ``backend.runtime.recording.recordings_dir()``).
    replay: the ``ReplayViewer`` the recordings endpoints drive (None: a new one, stopped at exit).
    library: the ``backend.library.Library`` served under /api/library, or a callable returning one (e.g. the
        ``LibraryProvider`` the workbench shares); None: opened on first use in ``data_dir`` (default
        ``$ICIVLA_DATA_DIR`` or ./data).
    to_microdemos: cuts episodes added through the API into micro-demos (None: the library's default builder).
    teleop: a ``backend.runtime.TeleopSession`` served under /api/teleop (None: no teleop endpoints).
    retrieval: the ``backend.runtime.retrieval.RetrievalService`` served under /api/retrieval (None: one on the same
        library with no retriever loaded: the map and stored vectors still answer, queries needing the encoder 503).
    """
    version = package_version()
    assets = assets_dir()
    app = FastAPI(title="ICI-VLA workbench", version=version)
    app.mount("/static", StaticFiles(directory=assets), name="static")
    install_error_handlers(app)  # 422s carry a one-line message and do not echo large payloads
    app.include_router(health_router(version, viser_url))
    app.include_router(tasks_router())
    app.include_router(recordings_router(recordings_dir or default_recordings_dir(), replay or ReplayViewer()))
    provider = LibraryProvider(library, data_dir)
    app.include_router(library_router(provider, to_microdemos))
    app.include_router(retrieval_router(retrieval or RetrievalService(provider)))
    if teleop is not None:
        app.include_router(teleop_router(teleop))

    @app.get("/", response_class=HTMLResponse)
    def index() -> HTMLResponse:
        page = (assets / "index.html").read_text(encoding="utf-8")
        page = page.replace("{{VISER_URL}}", html.escape(viser_url or "", quote=True)).replace("{{VERSION}}", version)
        return HTMLResponse(page)

    return app


__all__ = ["assets_dir", "create_app", "package_version"]

"""The FastAPI app factory: health, tasks, library, exports, retrieval, recordings, teleop and runs routers, the static
files and the landing page, behind the trust middleware (``backend/api/trust.py``: loopback Host, same-origin, JSON
bodies, body limit, the token when exposed) and the error handlers (``backend/api/errors.py``: every error JSON
with a message).

    app = create_app(viser_url="http://127.0.0.1:8080/", library=provider, teleop=teleop_session,
                     trust=TrustPolicy(port=8000))
"""

from __future__ import annotations

import html
from importlib import metadata, resources
from pathlib import Path

from fastapi import FastAPI
from fastapi.responses import HTMLResponse
from fastapi.staticfiles import StaticFiles

from backend.api.errors import install_error_handlers
from backend.api.middleware import TrustMiddleware
from backend.api.responses import document_shared_responses
from backend.api.routers.exports import ExportQuota
from backend.api.routers.exports import create_router as exports_router
from backend.api.routers.health import create_router as health_router
from backend.api.routers.library import create_router as library_router
from backend.api.routers.recordings import create_router as recordings_router
from backend.api.routers.retrieval import create_router as retrieval_router
from backend.api.routers.runs import create_router as runs_router
from backend.api.routers.tasks import create_router as tasks_router
from backend.api.routers.teleop import create_router as teleop_router
from backend.api.trust import TrustPolicy
from backend.library.provider import LibraryProvider
from backend.runtime.recording import ReplayViewer
from backend.runtime.recording import recordings_dir as default_recordings_dir
from backend.runtime.retrieval import RetrievalService

ASSETS_PACKAGE = "frontend_assets"  # the top-level data package shipped in the wheel (landing page, styles)


API_DESCRIPTION = """The workbench's HTTP API. Local-only by default: requests must name a loopback Host
(127.0.0.1, localhost, [::1]) with the bound port, browsers' Origins must be same-origin (or listed), and mutating
requests with a body must be JSON. A server bound beyond loopback requires the token printed at start on every
mutating request (header `X-ICIVLA-Token` or `Authorization: Bearer`). Every error is JSON `{detail, message}`;
a 422's `detail` is an array of `{loc, msg, type}`."""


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
               trust: TrustPolicy | None = None, export_quota: ExportQuota | None = None,
               retrieval: RetrievalService | None = None, runs=None) -> FastAPI:
    """Args:
    viser_url: where the viser UI is served (linked from the landing page and reported by /healthz).
    recordings_dir: where the ``.rrd`` recordings are (None: ``backend.runtime.recording.recordings_dir()``).
    replay: the ``ReplayViewer`` the recordings endpoints drive (None: a new one the app owns; it is closed with
        ``close_app``, which ``app.api_server.ApiServer.stop`` calls, or at the latest at interpreter exit).
    library: the ``backend.library.Library`` served under /api/library, or a callable returning one (e.g. the
        ``LibraryProvider`` the workbench shares); None: opened on first use in ``data_dir`` (default
        ``$ICIVLA_DATA_DIR`` or ./data).
    to_microdemos: cuts episodes added through the API into micro-demos (None: the library's default builder).
    teleop: a ``backend.runtime.TeleopSession`` served under /api/teleop (None: no teleop endpoints).
    trust: who may call (None: ``TrustPolicy()``, loopback Host names on any port, same-origin, no token).
    export_quota: the limits of ``<data dir>/exports`` (None: ``ExportQuota()``).
    retrieval: the ``backend.runtime.retrieval.RetrievalService`` served under /api/retrieval (None: one on the same
        library with no retriever loaded: the map and stored vectors still answer, queries needing the encoder 409).
    runs: a ``backend.runtime.runs.RunManager`` served under /api/runs (None: no runs endpoints).
    """
    from backend.library import default_data_dir

    version = package_version()
    assets = assets_dir()
    trust = trust or TrustPolicy()
    recordings_dir = recordings_dir or default_recordings_dir()
    provider = LibraryProvider(library, data_dir)
    app = FastAPI(title="ICI-VLA workbench", version=version, description=API_DESCRIPTION)
    app.mount("/static", StaticFiles(directory=assets), name="static")
    lib_dir = getattr(library, "data_dir", None) or data_dir or default_data_dir()
    install_error_handlers(app, {lib_dir: "<data dir>", recordings_dir: "<recordings dir>", Path.home(): "~"})
    app.include_router(health_router(version, viser_url))
    app.include_router(tasks_router())
    # owned (none passed in): a rerun viewer it starts must not outlive the app (two ports, up to 1 GiB): close_app
    app.state.owned_replay = ReplayViewer() if replay is None else None
    app.include_router(recordings_router(recordings_dir, replay or app.state.owned_replay))
    app.include_router(library_router(provider, to_microdemos))
    app.include_router(exports_router(provider, export_quota))
    app.include_router(retrieval_router(retrieval or RetrievalService(provider)))
    if teleop is not None:
        app.include_router(teleop_router(teleop))
    if runs is not None:
        app.include_router(runs_router(runs))

    @app.get("/", response_class=HTMLResponse, operation_id="landing_page")
    def index() -> HTMLResponse:
        page = (assets / "index.html").read_text(encoding="utf-8")
        page = page.replace("{{VISER_URL}}", html.escape(viser_url or "", quote=True)).replace("{{VERSION}}", version)
        return HTMLResponse(page)

    document_shared_responses(app)
    app.add_middleware(TrustMiddleware, policy=trust)
    return app


def close_app(app) -> None:
    """Release what ``create_app`` made for ``app`` itself (the rerun viewer when none was passed in); idempotent.
    What the caller passed in (library, sessions, a replay viewer) stays the caller's to stop."""
    owned = getattr(getattr(app, "state", None), "owned_replay", None)
    if owned is not None:
        owned.close()


__all__ = ["assets_dir", "close_app", "create_app", "package_version"]

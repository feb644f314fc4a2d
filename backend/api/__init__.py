"""The HTTP API (FastAPI) — the only door in: ``app`` (the factory), ``routers/`` (one per resource: health, tasks,
library, recordings, teleop), ``schemas/`` (pydantic models, one module per resource), ``errors`` (422 messages).

    from backend.api import create_app
    app = create_app(viser_url="http://127.0.0.1:8080/", library=provider, teleop=teleop_session)
"""

from backend.api.app import create_app

__all__ = ["create_app"]

"""HTTP API: health metadata, the task registry, the landing page."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient

from backend.api import create_app
from sim.tasks import REGISTRY

VISER_URL = "http://127.0.0.1:8080/"


@pytest.fixture(scope="module")
def client():
    with TestClient(create_app(viser_url=VISER_URL), base_url="http://127.0.0.1") as c:
        yield c


def test_healthz(client):
    r = client.get("/healthz")
    assert r.status_code == 200
    body = r.json()
    assert body["status"] == "ok"
    assert body["name"] == "icivla"
    assert body["version"]
    assert body["uptime_s"] >= 0
    assert body["metadata"]["viser_url"] == VISER_URL
    assert body["metadata"]["n_tasks"] == len(REGISTRY)


def test_tasks_lists_the_registry(client):
    r = client.get("/api/tasks")
    assert r.status_code == 200
    tasks = r.json()["tasks"]
    assert [t["name"] for t in tasks] == list(REGISTRY)
    for t in tasks:
        cls = REGISTRY[t["name"]]
        assert t["description"] == cls.description
        assert t["max_steps"] == cls.max_steps > 0


def test_landing_page_links_the_viewer(client):
    r = client.get("/")
    assert r.status_code == 200
    assert "text/html" in r.headers["content-type"]
    assert f'href="{VISER_URL}"' in r.text
    assert "/static/style.css" in r.text
    css = client.get("/static/style.css")
    assert css.status_code == 200 and "text/css" in css.headers["content-type"]


def test_unknown_path_is_404(client):
    assert client.get("/api/nope").status_code == 404

"""No 5xx from any input, and error bodies that tell the truth: the regressions of issue 10 (NaN/±Infinity and
non-JSON bodies, unbounded integers, strict numbers, handler-level 422s, server paths in messages, Allow headers)
and the OpenAPI document's responses."""

from __future__ import annotations

import asyncio
import hashlib
import json
from pathlib import Path

import pytest
from fastapi.exceptions import RequestValidationError
from fastapi.testclient import TestClient

from backend.api import create_app
from backend.api.errors import validation_error_handler
from backend.api.schemas.library import EpisodeIn
from backend.library import InvalidEpisode, Library, LibraryConfig
from backend.library.partitions import SEED_MAX
from backend.runtime import TeleopSession
from library_fixtures import cache_dir, cached_episode, variant, write_builder_files

LOCAL = "http://127.0.0.1"
JSON = {"content-type": "application/json"}


@pytest.fixture(scope="module")
def episode(pytestconfig, tmp_path_factory):
    return variant(cached_episode(cache_dir(pytestconfig, tmp_path_factory), seed=0), "err-a", frames=40)


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory, episode) -> Path:
    d = tmp_path_factory.mktemp("data")
    write_builder_files(d, [episode])
    return d


@pytest.fixture(scope="module")
def client(data_dir, episode):
    """The API with a (never started) teleop session: every request here is refused before it reaches the
    session's worker, except the gripper/target inputs, which only queue a value."""
    lib = Library(LibraryConfig(data_dir=data_dir))
    lib.add_episode(episode)
    session = TeleopSession(recordings_dir=data_dir / "recordings", library=lib)
    with TestClient(create_app(library=lib, teleop=session, recordings_dir=data_dir / "recordings"),
                    base_url=LOCAL) as c:
        yield c


def raw(client, method: str, url: str, body: str, content_type: str = "application/json"):
    return client.request(method, url, content=body.encode(), headers={"content-type": content_type})


def assert_json_error(r, status: int) -> dict:
    assert r.status_code == status, r.text
    body = r.json()
    assert body["message"] and "detail" in body, body
    return body


@pytest.mark.parametrize("method,url,body", [
    ("POST", "/api/teleop/gripper", '{"arm": "left", "opening": NaN}'),
    ("POST", "/api/teleop/gripper", '{"arm": "left", "opening": Infinity}'),
    ("POST", "/api/teleop/target", '{"arm": "left", "position": [0, -Infinity, 0.2]}'),
    ("POST", "/api/library/export", '{"name": NaN}'),
    ("POST", "/api/library/export", '{"episode_ids": [Infinity]}'),
    ("PATCH", "/api/library/episodes/err-a", '{"instruction": NaN}'),
    ("PATCH", "/api/library/episodes/err-a", '{"subtasks": [{"index": -Infinity, "name": "x"}]}'),
    ("POST", "/api/teleop/engage", '{"task": "SingleArmGrasp", "seed": NaN}'),
])
def test_nan_and_infinity_are_422_not_500(client, method, url, body):
    err = assert_json_error(raw(client, method, url, body), 422)
    assert isinstance(err["detail"], list) and all({"loc", "msg", "type"} <= set(e) for e in err["detail"])
    json.dumps(err, allow_nan=False)  # what the server sent is strict JSON


@pytest.mark.parametrize("url", ["/api/teleop/target", "/api/teleop/recording/start", "/api/library/export",
                                 "/api/teleop/recording/discard"])
def test_non_json_bodies_are_415(client, url):
    err = assert_json_error(raw(client, "POST", url, "{}", "text/plain"), 415)
    assert "text/plain" in err["message"]
    assert_json_error(raw(client, "POST", url, "a=1", "application/x-www-form-urlencoded"), 415)


def test_the_422_handler_survives_any_rejected_input():
    """Whatever input a validation error carries (bytes of a non-JSON body, NaN, a set), the body is strict JSON."""
    exc = RequestValidationError([
        {"type": "model_attributes_type", "loc": ("body",), "msg": "Input should be an object", "input": b"{}\xff"},
        {"type": "finite_number", "loc": ("body", "x"), "msg": "must be finite", "input": float("nan"),
         "ctx": {"error": ValueError("boom"), "limit": float("inf")}},
        {"type": "x", "loc": ("body", "y"), "msg": "odd", "input": {1, 2}},
    ])

    class Req:  # the handler reads only app.state.hidden_paths from the request
        app = type("A", (), {"state": type("S", (), {"hidden_paths": []})()})()

    resp = asyncio.run(validation_error_handler(Req(), exc))
    body = json.loads(resp.body)
    assert resp.status_code == 422 and len(body["detail"]) == 3
    assert body["detail"][0]["input"] == "<elided>" and body["detail"][1]["input"] == "nan"
    assert body["detail"][1]["ctx"] == {"error": "boom", "limit": "inf"}


def files_state(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha1(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("seed", [2**70, -(2**63) - 1, SEED_MAX + 1, -1])
def test_out_of_range_seeds_are_422_and_write_nothing(client, data_dir, episode, seed):
    before, history = files_state(data_dir / "library"), client.get("/api/library/history").json()
    payload = EpisodeIn.from_episode(variant(episode, f"seed-{abs(seed) % 1000}")).model_dump()
    err = assert_json_error(client.post("/api/library/episodes", json={**payload, "seed": seed}), 422)
    assert err["detail"][0]["loc"] == ["body", "seed"]
    assert files_state(data_dir / "library") == before
    assert client.get("/api/library/history").json() == history
    assert_json_error(client.post("/api/teleop/engage", json={"task": "SingleArmGrasp", "seed": seed}), 422)


def test_the_library_itself_rejects_a_huge_seed_before_writing(data_dir, episode):
    lib = Library(LibraryConfig(data_dir=data_dir))
    before = files_state(data_dir / "library")
    ep = variant(episode, "huge-seed")
    ep.seed = 2**70
    with pytest.raises(InvalidEpisode, match="seed"):
        lib.add_episode(ep)
    assert files_state(data_dir / "library") == before and not lib.has_episode("huge-seed")


def test_numbers_are_strict(client):
    for opening in (False, True, "0.5", None, [0.5]):
        err = assert_json_error(client.post("/api/teleop/gripper", json={"arm": "left", "opening": opening}), 422)
        assert err["detail"][0]["loc"] == ["body", "opening"]
    assert client.post("/api/teleop/gripper", json={"arm": "left", "opening": 1}).status_code == 204  # an int is ok
    assert_json_error(client.post("/api/teleop/engage", json={"task": "SingleArmGrasp", "seed": 1.5}), 422)
    assert_json_error(client.post("/api/teleop/engage", json={"task": "SingleArmGrasp", "seed": True}), 422)
    assert client.post("/api/teleop/target", json={"arm": "left", "position": [0, 0, 0.2],
                                                   "wxyz": [1e-300, 0, 0, 0]}).status_code == 204
    assert_json_error(client.post("/api/teleop/target", json={"arm": "left", "position": [0, 0, 0.2],
                                                              "wxyz": [0, 0, 0, 0]}), 422)


def test_what_the_schema_requires_the_handler_requires(client):
    spec = client.get("/openapi.json").json()["components"]["schemas"]
    assert spec["RelabelRequest"]["minProperties"] == 1 and spec["RelabelRequest"]["properties"]["subtasks"][
        "minItems"] == 1
    assert spec["SubtaskLabel"]["minProperties"] == 2
    for body in ({}, {"subtasks": []}, {"subtasks": [{"index": 0}]}, {"instruction": None}):
        err = assert_json_error(client.patch("/api/library/episodes/err-a", json=body), 422)
        assert isinstance(err["detail"], list)
    # a 422 raised by the handler (an index past the episode's subtasks) has the documented shape too
    err = assert_json_error(client.patch("/api/library/episodes/err-a", json={"subtasks": [{"index": 9,
                                                                                           "name": "x"}]}), 422)
    assert isinstance(err["detail"], list) and err["detail"][0]["loc"] == ["body"]


def test_error_bodies_show_no_server_path(client, data_dir):
    for r in (client.post("/api/recordings/nope.rrd/replay"),
              client.post("/api/library/export", json={"name": "one", "episode_ids": ["nope"]})):
        body = assert_json_error(r, 404)
        assert str(data_dir) not in r.text and str(Path.home()) not in r.text, body
    assert client.post("/api/library/export", json={"name": "one"}).status_code == 200
    r = client.post("/api/library/export", json={"name": "one"})
    assert_json_error(r, 409)
    assert str(data_dir) not in r.text
    assert_json_error(client.get("/api/nope"), 404)


def test_allow_lists_every_method_of_a_path(client):
    r = client.options("/api/library/episodes/err-a")
    assert r.status_code == 204 and r.headers["allow"] == "GET, PATCH, DELETE, OPTIONS"
    r = client.put("/api/library/episodes/err-a", json={})
    assert_json_error(r, 405)
    assert r.headers["allow"] == "GET, PATCH, DELETE, OPTIONS"
    assert client.options("/api/library/episodes").headers["allow"] == "GET, POST, OPTIONS"


def test_openapi_documents_every_response(client):
    spec = client.get("/openapi.json").json()
    for path, ops in spec["paths"].items():
        for method, op in ops.items():
            codes = set(op["responses"])
            assert {"400", "403", "413"} <= codes, (method, path, codes)
            if method in ("post", "patch", "delete", "put"):
                assert {"401", "415"} <= codes, (method, path, codes)
            if "422" in codes:
                assert op["responses"]["422"]["content"]["application/json"]["schema"]["$ref"].endswith(
                    "/ValidationErrorBody")
    paths = spec["paths"]
    assert {"404", "422"} <= set(paths["/api/library/episodes/{episode_id}"]["patch"]["responses"])
    assert {"409", "422", "503"} <= set(paths["/api/library/episodes"]["post"]["responses"])
    assert {"404", "409", "422"} <= set(paths["/api/library/export"]["post"]["responses"])
    assert {"404", "409"} <= set(paths["/api/teleop/engage"]["post"]["responses"])
    assert "404" in paths["/api/recordings/{name}/replay"]["post"]["responses"]
    links = paths["/api/library/episodes"]["get"]["responses"]["200"]["links"]
    assert links["get_episode"]["parameters"] == {"episode_id": "$response.body#/items/0/episode_id"}


def test_an_episode_that_cannot_be_exported_is_a_409_and_leaves_nothing(client, data_dir, episode):
    payload = EpisodeIn.from_episode(variant(episode, "no-images")).model_dump()
    assert client.post("/api/library/episodes", json={**payload, "images": None}).status_code == 201
    before = sorted(p.name for p in (data_dir / "exports").glob("*")) if (data_dir / "exports").exists() else []
    err = assert_json_error(client.post("/api/library/export", json={"name": "bad", "episode_ids": ["no-images"]}),
                            409)
    assert "camera images" in err["message"]
    assert sorted(p.name for p in (data_dir / "exports").glob("*")) == before

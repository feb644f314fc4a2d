"""Embed on insert and the retrieval audit API, on a real LanceDB library with a retriever trained here (one mining
cycle of the baby encoder, seconds): an item added after training is found at once with no rebuild and leaves with
its episode; GET /api/retrieval/query and /map answer, cache per library version, and refuse bad input."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient

from backend.api import create_app
from backend.library import Library, LibraryConfig
from backend.runtime.retrieval import NO_RETRIEVER, RetrievalService, default_checkpoint
from models.retriever.checkpoint import load_checkpoint
from models.retriever.embedder import Query
from models.retriever.index import Retriever
from retrieval_audit_fixtures import DIM, audit_library, trained_run
from retriever_fixtures import synthetic_episode, toy_builder

LOCAL = "http://127.0.0.1"  # the trust boundary answers loopback Host names only


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("audit")
    trained_run(d)
    return d


@pytest.fixture()
def setup(data_dir, tmp_path):
    lib = audit_library(tmp_path, load_checkpoint(default_checkpoint(data_dir)))  # indexed, no hook yet
    svc = RetrievalService(lib)
    assert svc.load(default_checkpoint(data_dir)), svc.error  # installs embed-on-insert
    client = TestClient(create_app(library=lib, retrieval=svc, recordings_dir=tmp_path / "rec"), base_url=LOCAL)
    return svc, lib, client


def test_default_checkpoint_is_the_newest_cycle(data_dir, tmp_path):
    assert default_checkpoint(data_dir) == data_dir / "retriever" / "full" / "cycle_1"
    assert default_checkpoint(tmp_path) is None


def test_item_added_after_training_is_found_at_once_and_leaves_with_its_episode(setup):
    svc, lib, _ = setup
    ep = synthetic_episode(77, "library")
    demos = toy_builder().from_episode(ep)
    d = demos[3]
    query = Query(d.global_instruction, d.subtask_instruction, {c: ep.images[c][d.start] for c in ep.images},
                  d.proprio)
    r = Retriever(lib, svc.embedder)
    assert all(not i.startswith(ep.episode_id) for i, _ in r.retrieve(query, k=3))
    n_history = len(lib.history())
    res = lib.add_episode(ep, demos)  # nothing but the add: the installed hook embeds in the same commit
    assert res.n_vectors == len(demos) and len(lib.history()) == n_history + 1
    assert all(v is not None for v in lib.vectors([m.demo_id for m in demos]).values())
    top, score = r.retrieve(query, k=1)[0]
    assert top == d.demo_id and score > 0.999
    lib.delete_episode(ep.episode_id)
    assert lib.vectors([m.demo_id for m in demos]) == {}  # its rows, vectors included, are gone
    assert r.retrieve(query, k=1)[0][0] != d.demo_id


def test_a_failing_embedder_loses_no_episode(setup):
    _, lib, _ = setup

    def broken(demos):
        raise RuntimeError("encoder down")

    lib.set_embedder(broken)
    ep = synthetic_episode(78, "library")
    res = lib.add_episode(ep, toy_builder().from_episode(ep))
    assert res.n_vectors == 0 and lib.has_episode(ep.episode_id)
    assert all(v is None for v in lib.vectors([f"{ep.episode_id}/0/0"]).values())
    with pytest.raises(TypeError, match="callable"):
        lib.set_embedder("not a function")


def test_query_returns_ranked_library_references_with_offline_dtw(setup):
    _, lib, client = setup
    rows, _ = lib.list_demos(partition="validation")
    q = rows[4]
    r = client.get("/api/retrieval/query", params={"demo_id": q["demo_id"], "k": 4})
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["query"]["demo_id"] == q["demo_id"] and body["query"]["partition"] == "validation"
    refs = body["references"]
    assert len(refs) == 4
    scores = [x["score"] for x in refs]
    assert scores == sorted(scores, reverse=True) and all(-1 <= s <= 1 + 1e-6 for s in scores)
    for x in refs:
        assert x["episode_id"] != q["episode_id"] and lib.get_demo(x["demo_id"])["partition"] == "library"
        assert x["offline"] is True and x["dtw"] >= 0
        assert set(x["image_urls"]) == {"overhead", "wrist_left", "wrist_right"}
        assert {"global_instruction", "subtask_instruction", "phase", "task"} <= set(x)
    img = client.get(refs[0]["image_urls"]["overhead"])
    assert img.status_code == 200 and img.content[:2] == b"\xff\xd8"
    lib_item = lib.list_demos(partition="library")[0][0]["demo_id"]  # a library item: never its own episode
    r = client.get(f"/api/retrieval/query?demo_id={lib_item}&k=50")
    assert r.status_code == 200
    assert all(x["episode_id"] != lib_item.split("/")[0] for x in r.json()["references"])


def test_query_refuses_unknown_ids_and_bad_k(setup):
    _, lib, client = setup
    r = client.get("/api/retrieval/query", params={"demo_id": "no-such/0/0", "k": 3})
    assert r.status_code == 404 and "no-such/0/0" in r.json()["detail"]
    some = lib.list_demos()[0][0]["demo_id"]
    for bad in (0, 51, -1, "x", 2.5):
        r = client.get("/api/retrieval/query", params={"demo_id": some, "k": bad})
        assert r.status_code == 422 and "k" in r.json()["message"], (bad, r.text)
    assert client.get("/api/retrieval/query").status_code == 422  # demo_id is required


def test_map_projects_every_library_vector_and_follows_the_version(setup):
    svc, lib, client = setup
    r = client.get("/api/retrieval/map")
    assert r.status_code == 200
    m = r.json()
    n_lib = lib.list_demos(partition="library")[1]
    assert len(m["points"]) == n_lib and m["version"] == lib.snapshot().seq and m["method"] == "pca"
    assert {p["subtask"] for p in m["points"]} == {"reach_cube", "lift_cube"}
    assert all(0 <= p["phase"] <= 1 for p in m["points"]) and 0.0 < m["explained"][0] <= 1.0
    assert svc.map() is svc.map()  # cached while the version stands
    ep = synthetic_episode(79, "library")
    lib.add_episode(ep, toy_builder().from_episode(ep))
    m2 = client.get("/api/retrieval/map").json()
    assert m2["version"] > m["version"] and len(m2["points"]) > n_lib
    assert any(p["demo_id"].startswith(ep.episode_id) for p in m2["points"])


def test_no_retriever_and_no_vectors_say_so(tmp_path):
    lib = Library(LibraryConfig(data_dir=tmp_path, vector_dim=DIM, keep_frames=False))
    ep = synthetic_episode(5, "library")
    lib.add_episode(ep, toy_builder().from_episode(ep))
    client = TestClient(create_app(library=lib, recordings_dir=tmp_path / "rec"), base_url=LOCAL)
    demo = lib.list_demos()[0][0]["demo_id"]
    r = client.get("/api/retrieval/query", params={"demo_id": demo, "k": 3})
    assert r.status_code == 409 and r.json()["detail"] == NO_RETRIEVER
    r = client.get("/api/retrieval/map")
    assert r.status_code == 409 and "no retriever loaded" in r.json()["detail"]
    svc = RetrievalService(lib, checkpoint=tmp_path / "missing")
    assert not svc.loaded and "not a retriever checkpoint" in svc.status()

"""Library HTTP API (``backend/api/routers/library.py``) with FastAPI's TestClient on real expert episodes."""

from __future__ import annotations

import base64
import io
from urllib.parse import quote

import pytest
from fastapi.testclient import TestClient
from PIL import Image

from backend.api import create_app
from backend.library import Library, LibraryConfig, lerobot
from backend.api.schemas.library import EpisodeIn
from library_fixtures import builder, cache_dir, cached_episode, variant, write_builder_files

BASE = "/api/library"
LOCAL = "http://127.0.0.1"  # the API answers only to loopback Host names


@pytest.fixture(scope="module")
def episode(pytestconfig, tmp_path_factory):
    return variant(cached_episode(cache_dir(pytestconfig, tmp_path_factory), seed=0), "api-a", frames=60)


@pytest.fixture(scope="module")
def payload(episode) -> dict:
    return EpisodeIn.from_episode(episode).model_dump()


@pytest.fixture(scope="module")
def client(tmp_path_factory, episode):
    data_dir = tmp_path_factory.mktemp("data")
    write_builder_files(data_dir, [episode])  # the server's default micro-demo builder reads these
    with TestClient(create_app(library=Library(LibraryConfig(data_dir=data_dir))), base_url=LOCAL) as c:
        yield c


@pytest.fixture(scope="module")
def added(client, payload, episode):
    """api-a (library, expert) and api-b (policy_train, teleop) added through the API."""
    r = client.post(f"{BASE}/episodes", json=payload)
    assert r.status_code == 201, r.text
    b = dict(payload, episode_id="api-b", partition="policy_train", source="teleop")
    assert client.post(f"{BASE}/episodes", json=b).status_code == 201
    return r.json()


def post_error(client, payload, **changes) -> tuple[int, str]:
    r = client.post(f"{BASE}/episodes", json={**payload, **changes})
    body = r.json()
    return r.status_code, body.get("message") or str(body.get("detail"))


def test_add_episode_cuts_it_into_micro_demos(client, added, episode):
    assert added["episode_id"] == "api-a" and added["dataset_path"] == "library/frames/api-a.npz"
    assert added["n_demos"] == len(builder([episode]).from_episode(episode))
    e = client.get(f"{BASE}/episodes/api-a").json()
    assert (e["n_demos"], e["length"], e["task"], e["source"]) == (added["n_demos"], 60, "SingleArmGrasp", "expert")
    assert [s["name"] for s in e["subtasks"]] == [s.name for s in episode.subtasks]
    page = client.get(f"{BASE}/episodes", params={"partition": "policy_train"}).json()
    assert page["total"] == 1 and page["items"][0]["episode_id"] == "api-b"


def test_list_filter_and_page_items(client, added):
    r = client.get(f"{BASE}/items", params={"limit": 500})
    assert r.status_code == 200
    body = r.json()
    assert body["total"] == 2 * added["n_demos"] == len(body["items"])
    assert "thumbnails" not in body["items"][0] and "actions" not in body["items"][0]
    assert body["items"][0]["demo_id"] == "api-a/0/0" and body["items"][0]["has_vector"] is False
    page = client.get(f"{BASE}/items", params={"offset": 3, "limit": 4}).json()
    assert [i["demo_id"] for i in page["items"]] == [i["demo_id"] for i in body["items"][3:7]]
    assert (page["offset"], page["limit"], page["total"]) == (3, 4, body["total"])
    f = client.get(f"{BASE}/items", params={"subtask": "grasp_cube", "partition": "policy_train",
                                            "source": "teleop", "task": "SingleArmGrasp"}).json()
    assert f["total"] > 0 and {(i["episode_id"], i["subtask_name"]) for i in f["items"]} == {("api-b", "grasp_cube")}
    assert client.get(f"{BASE}/items", params={"episode_id": "api-a"}).json()["total"] == added["n_demos"]
    assert client.get(f"{BASE}/items", params={"task": "Handover"}).json() == {"items": [], "total": 0, "offset": 0,
                                                                              "limit": 50}


@pytest.mark.parametrize("params", [{"limit": 0}, {"limit": 501}, {"offset": -1}, {"partition": "train"},
                                    {"source": "robot"}, {"limit": "ten"}])
def test_bad_list_parameters_are_422(client, params):
    r = client.get(f"{BASE}/items", params=params)
    assert r.status_code == 422
    assert list(params)[0] in r.json()["message"]


def test_get_one_item_with_thumbnails_and_images(client, added, episode):
    demo_id = "api-a/1/41"
    r = client.get(f"{BASE}/items/{demo_id}")
    assert r.status_code == 200, r.text
    d = r.json()
    assert d["demo_id"] == demo_id and d["start"] == 41 and d["subtask_index"] == 1
    assert len(d["actions"]) == d["horizon"] and len(d["actions"][0]) == 14 and len(d["proprio"]) == 14
    assert len(d["waypoints"]) == d["horizon"] and len(d["waypoints"][0]) == 2
    assert set(d["thumbnails"]) == {"overhead", "wrist_left", "wrist_right"} and d["images"] is None
    for cam, b64 in d["thumbnails"].items():
        with Image.open(io.BytesIO(base64.b64decode(b64))) as im:
            assert im.format == "JPEG" and max(im.size) <= 64
        img = client.get(d["image_urls"][cam])
        assert img.status_code == 200 and img.headers["content-type"] == "image/jpeg"
        assert img.content == base64.b64decode(b64)
    full = client.get(f"{BASE}/items/{demo_id}/images/overhead", params={"full": "true"})
    with Image.open(io.BytesIO(full.content)) as im:
        assert im.size == (episode.images["overhead"].shape[2], episode.images["overhead"].shape[1])
    with_images = client.get(f"{BASE}/items/{demo_id}", params={"images": "true"}).json()
    assert base64.b64decode(with_images["images"]["overhead"]) == full.content
    assert client.get(f"{BASE}/items/{quote(demo_id, safe='')}").json()["demo_id"] == demo_id  # percent-encoded


def test_unknown_ids_are_404(client, added):
    for method, url in [("get", f"{BASE}/items/nope/0/0"), ("get", f"{BASE}/items/api-a/0/0/images/nocam"),
                        ("get", f"{BASE}/items/nope/0/0/images/overhead"), ("get", f"{BASE}/episodes/nope"),
                        ("delete", f"{BASE}/episodes/nope")]:
        r = getattr(client, method)(url)
        assert r.status_code == 404, (url, r.text)
        assert "not found" in r.json()["detail"] or "no 'nocam' image" in r.json()["detail"]
    r = client.patch(f"{BASE}/episodes/nope", json={"instruction": "x"})
    assert r.status_code == 404 and "episode 'nope' not found" in r.json()["detail"]


def test_malformed_episodes_are_422_with_a_message(client, payload):
    a, p, g = payload["actions"], payload["proprio"], payload["gripper_pos"]
    spans = payload["subtasks"]
    frames = payload["images"]["overhead"]
    cases = [
        (dict(actions=[row[:13] for row in a[:5]]), "actions: expected shape (T, 14), got (5, 13)"),
        (dict(actions=[a[0], a[1][:3]]), "actions: ragged nested lists, expected shape (T, 14)"),
        (dict(proprio=p[:-1]), "proprio: 59 frames, actions have T = 60"),
        (dict(gripper_pos=[[xyz[:2] for xyz in f] for f in g]), "gripper_pos: expected shape (T, 2, 3), got (60, 2, 2)"),
        (dict(subtasks=[spans[0], {**spans[1], "end": 61}]), "subtasks[1] ('grasp_cube'): span [31, 61) must "
                                                             "satisfy 0 <= start < end <= T = 60"),
        (dict(subtasks=[spans[0], {**spans[1], "start": 20}]), "starts at 20, before the previous subtask ends (31)"),
        (dict(subtasks=[{**spans[0], "start": -1}]), "subtasks.0.start: Input should be greater than or equal to 0"),
        (dict(images={"overhead": frames[:10]}), "images['overhead']: 10 frames, actions have T = 60"),
        (dict(images={"overhead": ["@@@"] + frames[1:]}), "images['overhead'][0]: not valid base64"),
        (dict(images={"overhead": [base64.b64encode(b"GIF89a-nope").decode()] + frames[1:]}),
         "images['overhead'][0]: not a readable JPEG/PNG image"),
        (dict(images={"overhead": frames[:59] + payload["images"]["wrist_left"][:1]}),
         "images['overhead'][59]: size 96x72 differs from frame 0 (160x120)"),
        (dict(images={"Over Head": frames}), "camera key 'Over Head' must match"),
        (dict(task="FlyToTheMoon"), "task: unknown task 'FlyToTheMoon'"),
        (dict(partition="train"), "partition: Input should be"),
        (dict(episode_id="../etc"), "episode_id: String should match pattern"),
        (dict(color="red"), "color: Extra inputs are not permitted"),
        (dict(actions=None), "actions: Input should be a valid list"),
    ]
    for changes, message in cases:
        status, text = post_error(client, payload, **changes)
        assert status == 422, (changes.keys(), text)
        assert message in text, (message, text)
        assert len(text) < 2000  # the frames are not echoed back
    r = client.post(f"{BASE}/episodes", content=b"{not json", headers={"content-type": "application/json"})
    assert r.status_code == 422


def test_duplicate_episode_is_409_and_ids_are_assigned(client, added, payload, episode):
    r = client.post(f"{BASE}/episodes", json=payload)
    assert r.status_code == 409 and "already in the library" in r.json()["detail"]
    before = client.get(f"{BASE}/stats").json()["n_demos"]
    small = EpisodeIn.from_episode(variant(episode, "x", frames=35), image_format="PNG").model_dump()
    small.pop("episode_id")
    r = client.post(f"{BASE}/episodes", json=small)
    assert r.status_code == 201, r.text
    new_id = r.json()["episode_id"]
    assert new_id.startswith("teleop-")
    assert client.get(f"{BASE}/stats").json()["n_demos"] == before + r.json()["n_demos"]
    assert client.delete(f"{BASE}/episodes/{new_id}").status_code == 200


def test_relabel_episode_subtasks(client, added):
    r = client.patch(f"{BASE}/episodes/api-b", json={"subtasks": [{"index": 1, "instruction": "grab the cube"}]})
    assert r.status_code == 200, r.text
    assert r.json()["subtasks"][1]["instruction"] == "grab the cube"
    items = client.get(f"{BASE}/items", params={"episode_id": "api-b", "limit": 500}).json()["items"]
    assert {i["subtask_instruction"] for i in items if i["subtask_index"] == 1} == {"grab the cube"}
    a = client.get(f"{BASE}/items", params={"episode_id": "api-a", "limit": 500}).json()["items"]
    assert "grab the cube" not in {i["subtask_instruction"] for i in a}
    h = client.get(f"{BASE}/history", params={"limit": 1}).json()["entries"][0]
    assert h["op"] == "relabel" and h["episode_id"] == "api-b" and "grab the cube" in h["note"]
    for body, status, message in [
        ({"subtasks": [{"index": 9, "instruction": "x"}]}, 422, "subtask index 9 out of range"),
        ({}, 422, "nothing to relabel"),
        ({"subtasks": [{"index": 0}]}, 422, "changes neither name nor instruction"),
        ({"subtasks": [{"index": 0, "name": "a"}, {"index": 0, "name": "b"}]}, 422, "an index appears twice"),
        ({"instruction": ""}, 422, "instruction: String should have at least 1 character"),
    ]:
        r = client.patch(f"{BASE}/episodes/api-b", json=body)
        assert r.status_code == status, r.text
        assert message in (r.json().get("message") or r.json()["detail"])


def test_stats_and_history(client, added, episode):
    s = client.get(f"{BASE}/stats").json()
    assert s["n_episodes"] == 2 and s["n_demos"] == 2 * added["n_demos"] and s["n_vectors"] == 0
    assert {r["partition"]: r["count"] for r in s["demos_by_partition"]} == {"library": added["n_demos"],
                                                                           "policy_train": added["n_demos"]}
    assert {r["subtask_name"] for r in s["demos_by_subtask"]} == {sp.name for sp in episode.subtasks}
    assert s["size_bytes"] > 0
    h = client.get(f"{BASE}/history").json()["entries"]
    assert h[-1]["op"] == "create" and [e["episode_id"] for e in h if e["op"] == "add"][-2:] == ["api-b", "api-a"]
    assert all(e["demos_version"] >= 1 for e in h)


def test_export_writes_lerobot_v3(client, added):
    r = client.post(f"{BASE}/export", json={"name": "two", "task": "SingleArmGrasp"})
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["n_episodes"] == 2 and body["episode_ids"] == ["api-a", "api-b"]
    assert body["path"].endswith("exports/two")
    rows = lerobot.list_episodes(body["path"])
    assert [row["episode_id"] for row in rows] == ["api-a", "api-b"] and rows[0]["length"] == 60
    back = lerobot.read_episode(body["path"], 1, images=False)
    labels = client.get(f"{BASE}/episodes/api-b").json()["subtasks"]  # the library's labels, relabelled or not
    assert [(s.name, s.instruction) for s in back.subtasks] == [(s["name"], s["instruction"]) for s in labels]
    assert client.post(f"{BASE}/export", json={"name": "two"}).status_code == 409
    r = client.post(f"{BASE}/export", json={"name": "three", "episode_ids": ["nope"]})
    assert r.status_code == 404 and "episode 'nope' not found" in r.json()["detail"]
    assert client.post(f"{BASE}/export", json={"name": "../up"}).status_code == 422
    assert client.post(f"{BASE}/export", json={"name": "none", "partition": "evaluation"}).status_code == 404


def test_delete_episode(client, added, payload):
    b = dict(payload, episode_id="api-c")
    assert client.post(f"{BASE}/episodes", json=b).status_code == 201
    r = client.delete(f"{BASE}/episodes/api-c")
    assert r.status_code == 200 and r.json()["n_demos"] == added["n_demos"]
    assert client.get(f"{BASE}/episodes/api-c").status_code == 404
    assert client.get(f"{BASE}/items", params={"episode_id": "api-c"}).json()["total"] == 0
    assert client.get(f"{BASE}/history", params={"limit": 1}).json()["entries"][0]["op"] == "delete"
    assert client.delete(f"{BASE}/episodes/api-c").status_code == 404


def test_without_training_stats_adding_is_503_and_nothing_is_created_early(tmp_path, payload):
    data_dir = tmp_path / "fresh"
    with TestClient(create_app(data_dir=data_dir), base_url=LOCAL) as c:
        assert not data_dir.exists()  # the library opens on first use
        assert c.get(f"{BASE}/stats").json()["n_demos"] == 0
        assert (data_dir / "library").is_dir()
        r = c.post(f"{BASE}/episodes", json=payload)
        assert r.status_code == 503 and "norm_stats.json" in r.json()["detail"]
        assert c.get(f"{BASE}/stats").json()["n_episodes"] == 0

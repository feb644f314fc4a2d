"""The LanceDB demonstration library (``backend/library/store.py``) on a real expert episode; its vectors and
search are in test_store_search.py."""

from __future__ import annotations

import io
import threading

import numpy as np
import pytest
from PIL import Image

from backend.library.schema import SubtaskSpan
from backend.library import (
    BuilderUnavailable, DuplicateEpisode, InvalidEpisode, Library, LibraryConfig, LibraryError, NotFound,
    default_data_dir,
)
from library_fixtures import build, episode  # noqa: F401 (pytest fixtures)
from library_fixtures import assert_same_arrays, builder, fill, variant, write_builder_files


@pytest.fixture
def lib(tmp_path):
    return Library(LibraryConfig(data_dir=tmp_path, compact_every=0))


@pytest.fixture
def filled(lib, episode, build):
    return lib, fill(lib, episode, build)


def jpeg_size(data: bytes) -> tuple[int, int]:
    with Image.open(io.BytesIO(data)) as im:
        assert im.format == "JPEG"
        return im.size


def test_new_library_is_empty_and_on_disk(tmp_path, monkeypatch):
    monkeypatch.setenv("ICIVLA_DATA_DIR", str(tmp_path / "dd"))
    assert default_data_dir() == tmp_path / "dd"
    lib = Library()
    assert lib.root == tmp_path / "dd" / "library" and (lib.root / "lance").is_dir()
    assert lib.counts() == (0, 0)
    assert lib.list_demos() == ([], 0) and lib.list_episodes() == ([], 0)
    assert [h["op"] for h in lib.history()] == ["create"]
    assert lib.stats()["n_demos"] == 0
    monkeypatch.delenv("ICIVLA_DATA_DIR")
    assert default_data_dir().as_posix() == "data"


def test_reopening_with_another_vector_dim_raises(tmp_path):
    Library(LibraryConfig(data_dir=tmp_path, vector_dim=8))
    with pytest.raises(LibraryError, match="created with vector_dim=8, config asks for 16"):
        Library(LibraryConfig(data_dir=tmp_path, vector_dim=16))


def test_add_then_read_back_every_field(lib, episode, build):
    demos = build(episode)
    res = lib.add_episode(episode, demos)
    assert res.n_demos == len(demos) > 10 and lib.counts() == (len(demos), 1)
    assert res.dataset_path == "library/frames/ep-a.npz"

    # MicroDemo round trip (images included)
    back = lib.demos(episode_id="ep-a")
    assert [d.demo_id for d in back] == [d.demo_id for d in demos]
    for a, b in zip(demos, back):
        for key in ("proprio", "actions", "waypoints"):
            np.testing.assert_array_equal(getattr(a, key), getattr(b, key))
        assert (a.action_text, a.subtask_instruction, a.phase, a.start) == (
            b.action_text, b.subtask_instruction, pytest.approx(b.phase), b.start)
        assert a.images == b.images

    # one item: arrays, thumbnails (small JPEGs of main + wrist cameras), the pointer to the source frames
    d = lib.get_demo(demos[5].demo_id)
    assert d["actions"].shape == (d["horizon"], 14) and d["waypoints"].shape == (d["horizon"], 2, 3)
    assert set(d["thumbnails"]) == {"overhead", "wrist_left", "wrist_right"}
    for cam, th in d["thumbnails"].items():
        assert max(jpeg_size(th)) <= 64
        assert len(th) < len(demos[5].images[cam])
    assert "images" not in d
    assert lib.get_demo(demos[5].demo_id, images=True)["images"] == demos[5].images
    assert (d["episode_id"], d["start"], d["dataset_path"]) == ("ep-a", demos[5].start, "library/frames/ep-a.npz")
    assert d["has_vector"] is False
    assert lib.image(demos[5].demo_id, "overhead", full=True) == demos[5].images["overhead"]
    assert max(jpeg_size(lib.image(demos[5].demo_id, "wrist_right"))) <= 64

    # the episode row and its kept frames
    e = lib.get_episode("ep-a")
    assert (e["task"], e["length"], e["n_demos"], e["dataset_format"]) == ("SingleArmGrasp", episode.length,
                                                                           len(demos), "npz")
    assert [s["name"] for s in e["subtasks"]] == [s.name for s in episode.subtasks]
    assert_same_arrays(lib.load_episode("ep-a"), episode)


def test_unknown_ids_raise_not_found(lib):
    for call in (lambda: lib.get_demo("nope/0/0"), lambda: lib.get_episode("nope"),
                 lambda: lib.delete_episode("nope"), lambda: lib.relabel("nope", instruction="x"),
                 lambda: lib.image("nope/0/0", "overhead"), lambda: lib.snapshot(seq=99)):
        with pytest.raises(NotFound):
            call()


def test_filters_and_pages(filled):
    lib, eps = filled
    all_rows, total = lib.list_demos(limit=1000)
    assert total == len(all_rows) == lib.counts()[0]
    assert not {"images", "thumbnails", "vector", "actions", "proprio"} & set(all_rows[0])
    # pages tile the listing in a stable order (add order, then subtask, then start)
    paged = []
    for off in range(0, total, 7):
        rows, t = lib.list_demos(offset=off, limit=7)
        assert t == total
        paged += rows
    assert [r["demo_id"] for r in paged] == [r["demo_id"] for r in all_rows]
    assert [r["episode_id"] for r in all_rows[:3]] == ["ep-a"] * 3
    assert lib.list_demos(offset=total, limit=5) == ([], total)

    def ids(**f):
        rows, t = lib.list_demos(limit=1000, **f)
        assert t == len(rows)
        return rows

    assert {r["episode_id"] for r in ids(partition="policy_train")} == {"ep-b"}
    assert {r["episode_id"] for r in ids(source="teleop")} == {"ep-b"}
    assert {r["episode_id"] for r in ids(task="SingleArmGrasp")} == {"ep-a", "ep-b", "ep-c"}
    assert ids(task="Handover") == []
    grasp = ids(subtask="grasp_cube", partition="library")
    assert grasp and {r["subtask_name"] for r in grasp} == {"grasp_cube"}
    assert {r["episode_id"] for r in grasp} == {"ep-a", "ep-c"}
    assert len(ids(episode_id="ep-c")) < len(ids(episode_id="ep-a"))
    assert ids(episode_id="it's") == []  # quoted, not injected

    eps_rows, n = lib.list_episodes()
    assert n == 3 and [e["episode_id"] for e in eps_rows] == ["ep-a", "ep-b", "ep-c"]
    assert [e["episode_id"] for e in lib.list_episodes(partition="library", offset=1, limit=1)[0]] == ["ep-c"]


def test_duplicate_and_invalid_episodes_are_refused(lib, episode, build):
    lib.add_episode(episode, build(episode))
    before = lib.counts()
    with pytest.raises(DuplicateEpisode, match="'ep-a' is already in the library"):
        lib.add_episode(episode, build(episode))
    bad_id = variant(episode, "no/slashes")
    with pytest.raises(InvalidEpisode, match="episode_id 'no/slashes'"):
        lib.add_episode(bad_id, [])
    overlap = variant(episode, "ep-x")
    overlap.subtasks[1] = SubtaskSpan(overlap.subtasks[1].name, "x", overlap.subtasks[0].end - 5,
                                      overlap.subtasks[1].end)
    with pytest.raises(InvalidEpisode, match=r"subtasks\[1\].*must not overlap"):
        lib.add_episode(overlap, [])
    outside = variant(episode, "ep-y")
    outside.subtasks[-1].end = episode.length + 1
    with pytest.raises(InvalidEpisode, match=r"0 <= start < end <= T = 149|<= T ="):
        lib.add_episode(outside, [])
    shape = variant(episode, "ep-z")
    shape.proprio = shape.proprio[:, :13]
    with pytest.raises(InvalidEpisode, match=r"proprio: expected shape \(T, 14\), got \(149, 13\)|proprio"):
        lib.add_episode(shape, [])
    other = variant(episode, "ep-w")
    with pytest.raises(InvalidEpisode, match="belongs to episode 'ep-a', not 'ep-w'"):
        lib.add_episode(other, build(episode))
    assert lib.counts() == before
    assert [h["op"] for h in lib.history()] == ["add", "create"]


def test_relabel_updates_demos_keeps_order_and_is_recorded(filled):
    lib, eps = filled
    order = [r["demo_id"] for r in lib.list_demos(limit=1000)[0]]
    row = lib.relabel("ep-a", {1: {"instruction": "grab the cube, it's blue", "name": "grab"}},
                      instruction="lift the blue cube up")
    assert row["subtasks"][1] == {**row["subtasks"][1], "name": "grab", "instruction": "grab the cube, it's blue"}
    assert lib.get_episode("ep-a")["instruction"] == "lift the blue cube up"
    a = lib.list_demos(episode_id="ep-a", limit=1000)[0]
    assert {r["subtask_instruction"] for r in a if r["subtask_index"] == 1} == {"grab the cube, it's blue"}
    assert {r["subtask_name"] for r in a if r["subtask_index"] == 1} == {"grab"}
    assert {r["subtask_instruction"] for r in a if r["subtask_index"] == 0} == {eps[0].subtasks[0].instruction}
    assert {r["global_instruction"] for r in a} == {"lift the blue cube up"}
    assert {r["subtask_name"] for r in lib.list_demos(episode_id="ep-b", limit=1000)[0]} == {
        s.name for s in eps[1].subtasks}  # other episodes untouched
    assert lib.list_demos(subtask="grab", limit=1)[1] == sum(r["subtask_index"] == 1 for r in a)
    assert [r["demo_id"] for r in lib.list_demos(limit=1000)[0]] == order
    assert lib.load_episode("ep-a").subtasks[1].instruction == "grab the cube, it's blue"
    h = lib.history(limit=1)[0]
    assert h["op"] == "relabel" and h["episode_id"] == "ep-a" and "grab the cube" in h["note"]

    with pytest.raises(InvalidEpisode, match="subtask index 7 out of range"):
        lib.relabel("ep-a", {7: {"instruction": "x"}})
    with pytest.raises(InvalidEpisode, match="must not be empty"):
        lib.relabel("ep-a", {0: {"instruction": "  "}})
    with pytest.raises(InvalidEpisode, match="nothing to relabel"):
        lib.relabel("ep-a", {})
    seq = lib.snapshot().seq
    lib.relabel("ep-a", {1: {"name": "grab"}})  # no change: no commit
    assert lib.snapshot().seq == seq


def test_delete_removes_episode_demos_and_frames(filled):
    lib, eps = filled
    n_b = lib.list_demos(episode_id="ep-b")[1]
    before = lib.counts()
    assert lib.delete_episode("ep-b") == n_b
    assert lib.counts() == (before[0] - n_b, before[1] - 1)
    assert not lib.has_episode("ep-b") and lib.list_demos(episode_id="ep-b")[1] == 0
    assert not (lib.root / "frames/ep-b.npz").exists()
    h = lib.history(limit=1)[0]
    assert (h["op"], h["episode_id"], h["n_demos"], h["n_episodes"]) == ("delete", "ep-b", *lib.counts())
    # the versions are LanceDB table versions: the state before the delete is still readable
    old = lib.snapshot(seq=h["seq"] - 1)
    assert old.demos.count_rows("episode_id = 'ep-b'") == n_b
    assert h["demos_version"] > lib.history()[1]["demos_version"]


def test_history_lists_every_operation_with_versions(filled):
    lib, _ = filled
    lib.relabel("ep-c", {0: {"instruction": "reach"}})
    lib.delete_episode("ep-c")
    ops = [(h["op"], h["episode_id"]) for h in lib.history()]
    assert ops == [("delete", "ep-c"), ("relabel", "ep-c"), ("add", "ep-c"), ("add", "ep-b"), ("add", "ep-a"),
                   ("create", None)]
    seqs = [h["seq"] for h in lib.history()]
    assert seqs == sorted(seqs, reverse=True) and len(set(seqs)) == len(seqs)
    versions = [h["demos_version"] for h in reversed(lib.history())]
    assert versions == sorted(versions)


def test_stats_count_by_partition_task_subtask(filled):
    lib, eps = filled
    s = lib.stats()
    n = lib.counts()[0]
    assert s["n_demos"] == n and s["n_episodes"] == 3
    assert sum(r["count"] for r in s["demos_by_partition"]) == n
    assert {r["partition"]: r["count"] for r in s["episodes_by_partition"]} == {"library": 2, "policy_train": 1}
    assert {r["subtask_name"] for r in s["demos_by_subtask"]} == {sp.name for sp in eps[0].subtasks}
    assert s["demos_by_task"] == [{"task": "SingleArmGrasp", "count": n}]
    assert s["size_bytes"] > s["frames_bytes"] > 0


def test_pointer_to_a_lerobot_dataset_instead_of_kept_frames(lib, episode, build):
    lib.add_episode(episode, build(episode), dataset_path="datasets/expert", episode_index=3)
    e = lib.get_episode("ep-a")
    assert (e["dataset_path"], e["dataset_format"], e["episode_index"]) == ("datasets/expert", "lerobot_v3", 3)
    d = lib.list_demos(limit=1)[0][0]
    assert (d["dataset_path"], d["episode_index"]) == ("datasets/expert", 3)
    assert not (lib.root / "frames").exists() or not any((lib.root / "frames").iterdir())


def test_export_writes_a_real_lerobot_dataset(filled, tmp_path):
    from backend.library.lerobot import list_episodes

    lib, eps = filled
    out, ids = lib.export_lerobot(tmp_path / "exports/x", partition="library")
    assert ids == ["ep-a", "ep-c"]
    assert [r["episode_id"] for r in list_episodes(out)] == ids
    with pytest.raises(FileExistsError):
        lib.export_lerobot(out, partition="library")
    with pytest.raises(NotFound, match="no episodes"):
        lib.export_lerobot(tmp_path / "exports/y", task="Handover")


def test_default_builder_reads_the_training_stats(lib, episode):
    with pytest.raises(BuilderUnavailable, match="norm_stats.json"):
        lib.add_episode(episode)
    write_builder_files(lib.data_dir, [episode])
    res = lib.add_episode(episode)
    assert res.n_demos == len(builder([episode]).from_episode(episode))


def test_concurrent_writers_in_threads_all_commit(lib, episode, build):
    eps = [variant(episode, f"t-{i}", frames=40) for i in range(4)]
    demos = [build(e) for e in eps]
    errors = []

    def add(i):
        try:
            lib.add_episode(eps[i], demos[i])
        except Exception as e:  # pragma: no cover - reported below
            errors.append(e)

    threads = [threading.Thread(target=add, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    assert lib.counts() == (sum(map(len, demos)), 4)
    assert sorted(h["seq"] for h in lib.history()) == list(range(5))


def test_compaction_keeps_data_and_order(tmp_path, episode, build):
    lib = Library(LibraryConfig(data_dir=tmp_path, compact_every=2))
    for i in range(3):
        e = variant(episode, f"c-{i}", frames=40)
        lib.add_episode(e, build(e))
    ops = [h["op"] for h in lib.history()]
    assert ops == ["compact", "add", "add", "add", "create"]  # 3 fragments > 2: compacted into one
    rows = lib.list_demos(limit=1000)[0]
    assert [r["episode_id"] for r in rows] == sorted(r["episode_id"] for r in rows)
    assert lib.counts()[1] == 3
    e = variant(episode, "c-3", frames=40)  # the commit log still appends after its own compaction
    lib.add_episode(e, build(e))
    assert [h["op"] for h in lib.history(limit=2)] == ["add", "compact"]
    assert sorted(h["seq"] for h in lib.history()) == list(range(6))
    assert lib.counts()[1] == 4 and lib.list_demos(episode_id="c-3")[1] == len(build(e))

"""LeRobot v3 writer/reader on synthetic episodes (no simulation): layout, schema, stats, video decode, round trip,
file roll-over and atomic writes."""

from __future__ import annotations

import json

import av
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from backend.library.lerobot import (
    CODEBASE_VERSION,
    DATA_PATH,
    INFO_PATH,
    VIDEO_PATH,
    DatasetWriter,
    image_key,
    list_episodes,
    read_episode,
    read_info,
    read_tasks,
    write_dataset,
)
from backend.library.schema import EpisodeData, SubtaskSpan

CAMS = {"overhead": (48, 64), "wrist_left": (36, 48)}  # camera → (H, W)
LENGTHS = (40, 25, 31)
FPS = 50


def _frames(rng, t: int, h: int, w: int) -> np.ndarray:
    """A smooth scene with a moving coloured square: compresses like the sim's images, not like noise."""
    yy, xx = np.mgrid[0:h, 0:w]
    base = np.stack([xx * 255 // w, yy * 255 // h, np.full_like(xx, 90)], -1).astype(np.uint8)
    out = np.repeat(base[None], t, 0)
    x0, y0 = rng.integers(0, w // 2), rng.integers(0, h // 2)
    for i in range(t):
        x = (x0 + i) % (w - 8)
        out[i, y0 : y0 + 8, x : x + 8] = (220, 30, 30)
    return out


def make_episode(i: int, t: int, partition="library", executed=True, cams=CAMS) -> EpisodeData:
    rng = np.random.default_rng(i)
    half = t // 2
    return EpisodeData(
        episode_id=f"Synthetic-expert-{i:06d}", task="Synthetic", source="expert", partition=partition,
        instruction=("pick up the red cube", "pick up the blue cube")[i % 2],
        subtasks=[SubtaskSpan("reach", "reach the cube", 0, half), SubtaskSpan("lift", "lift the cube", half, t)],
        actions=rng.normal(size=(t, 14)).astype(np.float32), proprio=rng.normal(size=(t, 14)).astype(np.float32),
        gripper_pos=rng.normal(size=(t, 2, 3)).astype(np.float32),
        images={c: _frames(rng, t, h, w) for c, (h, w) in cams.items()},
        executed=rng.normal(size=(t, 14)).astype(np.float32) if executed else None, seed=1000 + i,
    )


@pytest.fixture(scope="module")
def episodes():
    return [make_episode(i, t) for i, t in enumerate(LENGTHS)]


@pytest.fixture(scope="module")
def ds(tmp_path_factory, episodes):
    return write_dataset(episodes, tmp_path_factory.mktemp("lerobot") / "ds")


def test_layout_files_exist(ds):
    for rel in [INFO_PATH, "meta/stats.json", "meta/tasks.parquet", "meta/subtasks.parquet",
                "meta/episodes/chunk-000/file-000.parquet", "data/chunk-000/file-000.parquet"]:
        assert (ds / rel).is_file(), rel
    for cam in CAMS:
        assert (ds / f"videos/observation.images.{cam}/chunk-000/file-000.mp4").is_file()
    assert not [p for p in ds.parent.iterdir() if p.name.startswith(".")], "temporary dirs left behind"
    assert not (ds / ".work").exists()


def test_info_json(ds, episodes):
    info = read_info(ds)
    for key in ["codebase_version", "robot_type", "total_episodes", "total_frames", "total_tasks", "chunks_size",
                "data_files_size_in_mb", "video_files_size_in_mb", "fps", "splits", "data_path", "video_path",
                "features"]:
        assert key in info, key
    assert info["codebase_version"] == CODEBASE_VERSION == "v3.0"
    assert info["fps"] == FPS and info["total_episodes"] == 3 and info["total_frames"] == sum(LENGTHS)
    assert info["total_tasks"] == 2 and info["splits"] == {"train": "0:3"}
    assert info["data_path"] == DATA_PATH == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    assert info["video_path"] == VIDEO_PATH == "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
    f = info["features"]
    for key, dim in [("observation.state", 14), ("action", 14), ("executed_action", 14),
                     ("observation.gripper_pos", 6)]:
        assert f[key]["dtype"] == "float32" and f[key]["shape"] == [dim] and len(f[key]["names"]) == dim
    assert f["observation.state"]["names"][:2] == ["left_waist", "left_shoulder"]
    for key in ["frame_index", "episode_index", "index", "task_index", "subtask_index"]:
        assert f[key] == {"dtype": "int64", "shape": [1], "names": None}
    assert f["timestamp"]["dtype"] == "float32"
    for cam, (h, w) in CAMS.items():
        v = f[image_key(cam)]
        assert v["dtype"] == "video" and v["shape"] == [h, w, 3] and v["names"] == ["height", "width", "channels"]
        assert v["info"]["video.codec"] == "h264" and v["info"]["video.fps"] == FPS
        assert (v["info"]["video.height"], v["info"]["video.width"]) == (h, w)
        assert v["info"]["video.pix_fmt"] == "yuv420p" and v["info"]["has_audio"] is False


def test_data_parquet_columns_and_index_contiguity(ds):
    t = pq.read_table(ds / "data/chunk-000/file-000.parquet")
    s = t.schema
    for key, dim in [("observation.state", 14), ("action", 14), ("executed_action", 14),
                     ("observation.gripper_pos", 6)]:
        assert s.field(key).type == pa.list_(pa.float32(), dim), key
    assert s.field("timestamp").type == pa.float32()
    for key in ["frame_index", "episode_index", "index", "task_index", "subtask_index"]:
        assert s.field(key).type == pa.int64(), key
    d = t.to_pydict()
    assert d["index"] == list(range(sum(LENGTHS)))
    expect_ep = [e for e, n in enumerate(LENGTHS) for _ in range(n)]
    expect_frame = [i for n in LENGTHS for i in range(n)]
    assert d["episode_index"] == expect_ep and d["frame_index"] == expect_frame
    np.testing.assert_allclose(d["timestamp"], np.array(expect_frame) / FPS, atol=1e-6)
    assert set(d["subtask_index"]) == {0, 1}


def test_episode_metadata_ranges(ds, episodes):
    rows = list_episodes(ds)
    assert [r["episode_index"] for r in rows] == [0, 1, 2]
    start = 0
    tasks = read_tasks(ds)
    for r, ep, n in zip(rows, episodes, LENGTHS):
        assert r["length"] == n and r["dataset_from_index"] == start and r["dataset_to_index"] == start + n
        assert r["data/chunk_index"] == 0 and r["data/file_index"] == 0
        assert r["meta/episodes/chunk_index"] == 0 and r["meta/episodes/file_index"] == 0
        for cam in CAMS:
            k = f"videos/{image_key(cam)}"
            assert r[f"{k}/chunk_index"] == 0 and r[f"{k}/file_index"] == 0
            assert r[f"{k}/from_timestamp"] == pytest.approx(start / FPS)
            assert r[f"{k}/to_timestamp"] == pytest.approx((start + n) / FPS)
        assert r["tasks"] == [ep.instruction] and ep.instruction in tasks
        assert r["episode_id"] == ep.episode_id and r["partition"] == "library" and r["seed"] == ep.seed
        assert r["task_family"] == "Synthetic" and r["source"] == "expert" and r["success"] is True
        assert r["subtask_names"] == ["reach", "lift"] and r["subtask_instructions"] == ["reach the cube",
                                                                                         "lift the cube"]
        assert r["subtask_start_frames"] == [0, n // 2] and r["subtask_end_frames"] == [n // 2, n]
        start += n
    frames = pq.read_table(ds / "data/chunk-000/file-000.parquet").to_pydict()
    for r in rows:
        ti = set(frames["task_index"][r["dataset_from_index"] : r["dataset_to_index"]])
        assert ti == {tasks.index(r["tasks"][0])}
    # per-episode stats columns, as LeRobot writes them
    full = pq.read_table(ds / "meta/episodes/chunk-000/file-000.parquet").column_names
    assert "stats/action/mean" in full and f"stats/{image_key('overhead')}/std" in full


def test_tasks_parquet_reads_as_a_pandas_index(ds):
    t = pq.read_table(ds / "meta/tasks.parquet")
    assert t.column_names == ["task_index", "task"]
    meta = json.loads(t.schema.metadata[b"pandas"])
    assert meta["index_columns"] == ["task"]  # pandas.read_parquet → DataFrame indexed by the task string
    assert read_tasks(ds) == ["pick up the red cube", "pick up the blue cube"]
    sub = pq.read_table(ds / "meta/subtasks.parquet").to_pydict()
    assert sub == {"subtask_index": [0, 1], "subtask": ["reach the cube", "lift the cube"]}


def test_stats_json(ds, episodes):
    stats = json.loads((ds / "meta/stats.json").read_text())
    info = read_info(ds)
    assert set(stats) == set(info["features"])
    for key, st in stats.items():
        assert {"min", "max", "mean", "std", "count", "q01", "q10", "q50", "q90", "q99"} <= set(st), key
    acts = np.concatenate([e.actions for e in episodes]).astype(np.float64)
    np.testing.assert_allclose(stats["action"]["mean"], acts.mean(0), rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(stats["action"]["std"], acts.std(0), rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(stats["action"]["min"], acts.min(0), rtol=1e-6)
    np.testing.assert_allclose(stats["action"]["max"], acts.max(0), rtol=1e-6)
    assert stats["action"]["count"] == [sum(LENGTHS)]
    for cam in CAMS:
        s = stats[image_key(cam)]
        for name in ("min", "max", "mean", "std", "q50"):
            a = np.array(s[name])
            assert a.shape == (3, 1, 1) and (a >= 0).all() and (a <= 1).all(), (cam, name)
        px = np.concatenate([e.images[cam] for e in episodes]).reshape(-1, 3) / 255.0
        np.testing.assert_allclose(np.array(s["mean"]).ravel(), px.mean(0), atol=0.02)


def test_videos_decode_to_the_right_frames(ds):
    for cam, (h, w) in CAMS.items():
        with av.open(str(ds / f"videos/{image_key(cam)}/chunk-000/file-000.mp4")) as c:
            frames = list(c.decode(video=0))
            tb = c.streams.video[0].time_base
        assert len(frames) == sum(LENGTHS)
        assert all((f.height, f.width) == (h, w) for f in frames)
        # frame i of the file sits at i / fps: the episodes' from/to timestamps address them exactly
        assert max(abs(float(f.pts * tb) - i / FPS) for i, f in enumerate(frames)) < 1e-6


def test_read_episode_round_trip(ds, episodes):
    for i, ep in enumerate(episodes):
        r = read_episode(ds, i)
        for name in ("actions", "proprio", "gripper_pos", "executed"):
            a, b = getattr(r, name), getattr(ep, name)
            assert a.dtype == np.float32 and np.array_equal(a, b), name
        assert r.gripper_pos.shape == (LENGTHS[i], 2, 3)
        assert (r.episode_id, r.task, r.partition, r.source, r.instruction, r.seed, r.success, r.fps) == (
            ep.episode_id, ep.task, ep.partition, ep.source, ep.instruction, ep.seed, ep.success, ep.fps)
        assert r.subtasks == ep.subtasks
        for cam in CAMS:
            got, want = r.images[cam], ep.images[cam]
            assert got.shape == want.shape and got.dtype == np.uint8
            mae = np.abs(got.astype(np.int16) - want).mean()
            assert mae < 6.0, f"{cam} episode {i}: mean abs error {mae:.2f} (lossy H.264, bound 6/255)"
    no_images = read_episode(ds, 1, images=False)
    assert no_images.images == {} and np.array_equal(no_images.actions, episodes[1].actions)
    with pytest.raises(IndexError):
        read_episode(ds, 3)


def test_episodes_read_the_same_from_a_file_rewritten_without_row_group_statistics(ds, episodes, tmp_path):
    """The reader finds an episode's rows from the footer's statistics (one row group per episode, as written);
    a data file rewritten by another tool as one row group without statistics reads the same, whole-file filtered."""
    import shutil

    import pyarrow.parquet as pq

    copy = tmp_path / "ds"
    shutil.copytree(ds, copy)
    (data_file,) = sorted((copy / "data").rglob("*.parquet"))
    assert pq.ParquetFile(data_file).metadata.num_row_groups == len(LENGTHS)
    table = pq.read_table(data_file)
    pq.write_table(table, data_file, row_group_size=len(table) + 1, write_statistics=False)
    assert pq.ParquetFile(data_file).metadata.num_row_groups == 1
    for i, ep in enumerate(episodes):
        r = read_episode(copy, i, images=False)
        assert np.array_equal(r.actions, ep.actions) and np.array_equal(r.proprio, ep.proprio), i


def test_episode_without_executed_actions_stores_the_labels(tmp_path):
    ep = make_episode(7, 12, executed=False)
    out = write_dataset([ep], tmp_path / "teleop")
    assert np.array_equal(read_episode(out, 0, images=False).executed, ep.actions)


def test_files_roll_over_at_episode_boundaries(tmp_path, episodes):
    out = write_dataset(episodes, tmp_path / "small", data_files_size_in_mb=1e-3, video_files_size_in_mb=1e-3,
                        chunks_size=2)
    rows = list_episodes(out)
    assert [(r["data/chunk_index"], r["data/file_index"]) for r in rows] == [(0, 0), (0, 1), (1, 0)]
    assert (out / "data/chunk-001/file-000.parquet").is_file()
    key = image_key("overhead")
    assert [r[f"videos/{key}/file_index"] for r in rows] == [0, 1, 0]
    assert all(r[f"videos/{key}/from_timestamp"] == 0.0 for r in rows)  # each episode starts a new file here
    for i, ep in enumerate(episodes):
        r = read_episode(out, i)
        assert np.array_equal(r.actions, ep.actions) and r.images["overhead"].shape == ep.images["overhead"].shape


def test_a_failure_midway_leaves_no_dataset(tmp_path, episodes):
    def broken():
        yield episodes[0]
        yield episodes[1]
        raise RuntimeError("killed")

    with pytest.raises(RuntimeError, match="killed"):
        write_dataset(broken(), tmp_path / "ds")
    assert list(tmp_path.iterdir()) == [], "neither the dataset nor its temporary directory may remain"


def test_existing_dataset_is_kept_unless_overwrite(tmp_path, episodes):
    out = write_dataset(episodes[:1], tmp_path / "ds")
    with pytest.raises(FileExistsError):
        write_dataset(episodes[1:2], out)
    assert read_info(out)["total_frames"] == LENGTHS[0]
    def broken():
        yield episodes[1]
        raise RuntimeError("killed")

    with pytest.raises(RuntimeError):  # a failed overwrite keeps the old dataset
        write_dataset(broken(), out, overwrite=True)
    assert read_info(out)["total_frames"] == LENGTHS[0]
    write_dataset(episodes[1:2], out, overwrite=True)
    assert read_info(out)["total_frames"] == LENGTHS[1]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]


def test_mismatched_cameras_and_empty_datasets_are_rejected(tmp_path, episodes):
    other = make_episode(9, 10, cams={"overhead": (24, 32)})
    with pytest.raises(ValueError, match="cameras"):
        write_dataset([episodes[0], other], tmp_path / "bad")
    with pytest.raises(ValueError, match="at least one episode"):
        write_dataset([], tmp_path / "empty")
    assert list(tmp_path.iterdir()) == []
    (tmp_path / "x").mkdir()
    with pytest.raises(FileExistsError):
        DatasetWriter(tmp_path)


def test_a_killed_writer_leaves_no_dataset_and_its_leftovers_are_cleared(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "ds"
    code = f"""
import sys, time
sys.path.insert(0, {os.path.dirname(__file__)!r})
from test_lerobot_v3 import make_episode
from backend.library.lerobot import write_dataset
def slow():
    for i in range(100):
        yield make_episode(i, 20)
        print("episode", i, flush=True)
        time.sleep(0.2)
write_dataset(slow(), {str(out)!r})
"""
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True,
                            cwd=os.path.dirname(os.path.dirname(__file__)))
    try:
        assert proc.stdout.readline().startswith("episode 0")  # it is writing
        time.sleep(0.3)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert not out.exists(), "a killed writer must not leave a dataset at out_dir"
    leftovers = [p for p in tmp_path.iterdir() if p.name.startswith(".ds.partial-")]
    assert leftovers, "the killed writer's hidden staging dir is expected here"
    write_dataset([make_episode(0, 10)], out)  # the next writer clears dead writers' leftovers
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]

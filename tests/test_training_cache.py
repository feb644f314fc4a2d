"""The training cache: rows at 10 Hz decoded once from real mp4s into memory maps — identical to decoding the
episode, labels and subtasks aligned, chunks as the codec cuts them, held camera frames refused, bad caches and
inputs rejected with clear errors, and the CLI verb."""

from __future__ import annotations

import json

import numpy as np
import pytest

from app.cli import main
from backend.library.lerobot import list_episodes, read_episode, write_dataset
from backend.library.schema import EpisodeData, SubtaskSpan
from backend.library.training_cache import (
    CacheError, TrainingCache, TrainingCacheConfig, build_cache, build_partition_cache,
)
from models.normalization import NormStats
from models.text_actions import TextActionCodec, TextActionConfig

CAMS = {"overhead": (24, 32), "wrist_left": (12, 16)}  # (H, W)


def _episode(i: int, length: int, camera_every: int = 5) -> EpisodeData:
    """Frames whose content changes every ``camera_every`` frames (held in between, as generated ones are)."""
    rng = np.random.default_rng(i)
    images = {}
    for cam, (h, w) in CAMS.items():
        fresh = rng.integers(0, 256, (length // camera_every + 1, h // 4, w // 4, 1), dtype=np.uint8)
        fresh = fresh.repeat(4, axis=1).repeat(4, axis=2).repeat(3, axis=3)  # grey 4x4 blocks survive H.264
        images[cam] = fresh[np.arange(length) // camera_every]
    t = np.arange(length, dtype=np.float32)[:, None]
    f32 = lambda a: np.asarray(a, np.float32)  # noqa: E731  (episodes hold float32, as the dataset does)
    cut = length // 3
    return EpisodeData(
        episode_id=f"Fake-expert-{i:06d}", task="FakeTask" if i % 2 else "OtherTask", source="expert",
        partition="policy_train", instruction=f"do thing {i % 2}",
        subtasks=[SubtaskSpan("a", "first", 0, cut), SubtaskSpan("b", "second", cut, length - 2)],
        actions=f32(np.sin(t / 7 + np.arange(14)) + i), proprio=f32(np.cos(t / 5 + np.arange(14))),
        gripper_pos=f32(np.tile(t[:, :, None] / 100, (1, 2, 3))), images=images,
        executed=f32(np.sin(t / 7 + np.arange(14)) + i + 0.01), seed=i, camera_every=camera_every)


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    root = tmp_path_factory.mktemp("gen") / "episodes"
    eps = [_episode(0, 23), _episode(1, 40), _episode(2, 17)]
    write_dataset(eps, root / "policy_train")
    return root, eps


@pytest.fixture(scope="module")
def cache(generated):
    root, _ = generated
    summary = build_cache(root, TrainingCacheConfig(partitions=("policy_train",), workers=2))
    return summary, TrainingCache.open(summary["partitions"]["policy_train"]["out"])


def test_rows_are_the_decoded_frames_every_5th(generated, cache):
    root, eps = generated
    summary, c = cache
    assert len(c) == summary["rows"] == sum(-(-e.length // 5) for e in eps) == 5 + 8 + 4
    assert isinstance(c.images["overhead"], np.memmap) and not c.images["overhead"].flags.writeable
    for i, meta in enumerate(list_episodes(root / "policy_train")):
        decoded = read_episode(root / "policy_train", meta["episode_index"])
        rows = c.episode_rows(i)
        t = np.arange(0, decoded.length, 5)
        assert c.row_frame[rows].tolist() == t.tolist() and (c.row_episode[rows] == i).all()
        for cam in CAMS:
            np.testing.assert_array_equal(c.images[cam][rows], decoded.images[cam][t])  # the same decode
            assert np.abs(c.images[cam][rows].astype(int) - eps[i].images[cam][t]).mean() < 8  # lossy H.264
        np.testing.assert_array_equal(c.proprio[rows], eps[i].proprio[t])
        np.testing.assert_array_equal(c.actions[rows], eps[i].actions[t])
        np.testing.assert_array_equal(c.episode_actions(i), eps[i].actions)
        np.testing.assert_array_equal(c.executed_50hz[slice(*c.episodes[i]["frames"])], eps[i].executed)
        np.testing.assert_array_equal(c.episode_gripper_pos(i), eps[i].gripper_pos)
        spans = eps[i].subtasks
        want = [next((k for k, s in enumerate(spans) if s.start <= x < s.end), -1) for x in t]
        assert c.row_subtask[rows].tolist() == want
        assert c.tasks[c.row_task[rows][0]] == eps[i].task == c.episodes[i]["task"]
        assert c.episodes[i]["subtasks"][1]["instruction"] == "second" and c.episodes[i]["seed"] == i


def test_a_chunk_from_the_cache_is_the_codecs_chunk(generated, cache):
    _, eps = generated
    _, c = cache
    codec = TextActionCodec(TextActionConfig(), NormStats.fit([e.actions for e in eps], [e.proprio for e in eps]))
    for i, ep in enumerate(eps):
        for t in range(0, ep.length, 5):
            row = c.row_of(i, t)
            assert c.row_frame[row] == t
            np.testing.assert_array_equal(codec.chunk(c.episode_actions(i), t), codec.chunk(ep.actions, t))
    with pytest.raises(KeyError, match="not cached"):
        c.row_of(0, 3)


def test_index_json_records_build_and_size(cache):
    summary, c = cache
    idx = json.loads((c.root / "index.json").read_text())
    assert idx["every"] == 5 and idx["rate_hz"] == 10 and idx["rows"] == len(c)
    assert idx["cameras"] == {k: [h, w, 3] for k, (h, w) in CAMS.items()}
    assert idx["bytes"] == summary["partitions"]["policy_train"]["bytes"] > len(c) * (24 * 32 + 12 * 16) * 3
    assert idx["build_s"] > 0 and [e["episode_id"] for e in idx["episodes"]][0] == "Fake-expert-000000"


def test_held_frames_are_refused_and_nothing_is_left(generated, tmp_path):
    root, _ = generated
    with pytest.raises(CacheError, match="refresh every 5 frames.*would cache held images"):
        build_partition_cache(root / "policy_train", tmp_path / "c", TrainingCacheConfig(every=3))
    assert list(tmp_path.iterdir()) == []


def test_resize_cameras_subset_and_overwrite(generated, tmp_path):
    root, _ = generated
    cfg = TrainingCacheConfig(every=10, cameras=("overhead",), sizes={"overhead": (16, 12)})
    s = build_partition_cache(root / "policy_train", tmp_path / "c", cfg)
    c = TrainingCache.open(tmp_path / "c")
    assert set(c.images) == {"overhead"} and c.images["overhead"].shape == (s["rows"], 12, 16, 3)
    assert c.row_frame[c.episode_rows(1)].tolist() == [0, 10, 20, 30]
    with pytest.raises(FileExistsError):
        build_partition_cache(root / "policy_train", tmp_path / "c", cfg)
    build_partition_cache(root / "policy_train", tmp_path / "c", cfg, overwrite=True)
    with pytest.raises(ValueError, match="not in"):
        build_partition_cache(root / "policy_train", tmp_path / "d", TrainingCacheConfig(cameras=("nope",)))
    with pytest.raises(ValueError, match="partitions"):
        TrainingCacheConfig(partitions=("test",))


def test_a_damaged_or_foreign_cache_is_refused(generated, tmp_path):
    root, _ = generated
    build_partition_cache(root / "policy_train", tmp_path / "c", TrainingCacheConfig(cameras=("wrist_left",)))
    with pytest.raises(CacheError, match="not a training cache"):
        TrainingCache.open(tmp_path)
    np.save(tmp_path / "c" / "proprio.npy", np.zeros((3, 14), np.float32))  # truncated
    with pytest.raises(CacheError, match="proprio.npy.*index says"):
        TrainingCache.open(tmp_path / "c")
    idx = json.loads((tmp_path / "c" / "index.json").read_text())
    (tmp_path / "c" / "index.json").write_text(json.dumps({**idx, "version": 99}))
    with pytest.raises(CacheError, match="version 99.*rebuild"):
        TrainingCache.open(tmp_path / "c")


def test_cli_cache(generated, tmp_path, capsys):
    root, _ = generated
    args = ["data", "cache", "--src", str(root), "--partitions", "policy_train", "--out", str(tmp_path / "c"),
            "--workers", "1", "--size", "overhead=16x12", "--result", str(tmp_path / "r.json"), "--json"]
    assert main(args) == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert res["rows"] == 17 and res["partitions"]["policy_train"]["cameras"]["overhead"] == [12, 16, 3]
    assert json.loads((tmp_path / "r.json").read_text())["training_cache"]["bytes"] == res["bytes"]
    assert TrainingCache.open(tmp_path / "c" / "policy_train").images["overhead"].shape[1:] == (12, 16, 3)
    assert main(args) == 2 and "exists" in capsys.readouterr().err
    assert main(["data", "cache", "--src", str(tmp_path), "--json"]) == 2
    assert main(["data", "cache", "--src", str(root), "--size", "overhead:16", "--json"]) == 2


def test_max_episodes_caches_the_first_n_and_the_planner_rebuilds_on_another_cap(generated, tmp_path):
    from models.planner.cache import partition_caches
    from models.planner.configuration_detector import DetectorConfig

    root, eps = generated
    s = build_partition_cache(root / "policy_train", tmp_path / "c", TrainingCacheConfig(max_episodes=2))
    c = TrainingCache.open(tmp_path / "c")
    assert s["episodes"] == 2 and len(c.episodes) == 2
    assert c.row_frame[c.episode_rows(1)].tolist() == list(range(0, 40, 5))  # episode 1 (40 frames), not 2 (17)
    index = json.loads((tmp_path / "c" / "index.json").read_text())
    assert index["max_episodes"] == 2 and index["source_episodes"] == 3
    with pytest.raises(ValueError, match="max_episodes"):
        TrainingCacheConfig(max_episodes=0)

    cfg = DetectorConfig(cameras=("overhead",), image_sizes={"overhead": (32, 24)})
    (capped,) = partition_caches(root, tmp_path / "p", ["policy_train"], cfg, max_episodes={"policy_train": 1})
    assert len(capped.episodes) == 1
    (again,) = partition_caches(root, tmp_path / "p", ["policy_train"], cfg, max_episodes={"policy_train": 1})
    assert len(again.episodes) == 1  # reused as it is
    (whole,) = partition_caches(root, tmp_path / "p", ["policy_train"], cfg)  # another cap: rebuilt, all three
    assert len(whole.episodes) == 3 and json.loads((tmp_path / "p" / "policy_train" / "index.json").read_text())[
        "max_episodes"] is None

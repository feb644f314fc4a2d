"""Lossless export (``backend.library.lerobot.remux``): a LeRobot v3 dataset exported again — by ``icivla data
export --src`` or from the library after a re-import — keeps its encoded video packets, so every decoded frame is
bit-identical; image statistics describe the frames a reader decodes; frames outside every subtask map to an
explicit "none" subtask the way LeRobot 0.4.4 reads it (``meta.subtasks.iloc[subtask_index].name``)."""

from __future__ import annotations

import json

import av
import numpy as np
import pyarrow.parquet as pq
import pytest

from app.cli import main as cli
from backend.library import Library, LibraryConfig
from backend.library.lerobot import (
    NO_SUBTASK, VideoConfig, export_episodes, image_key, image_stats, list_episodes, read_episode, read_info,
    write_dataset,
)
from backend.library.lerobot.layout import SUBTASKS_PATH
from backend.library.lerobot.remux import extract_episode, stream_matches
from backend.library.schema import EpisodeData, SubtaskSpan
from library_fixtures import write_builder_files

CAMS = {"overhead": (48, 64), "wrist_left": (36, 48)}  # camera → (H, W)
LENGTHS = (40, 25, 31)


def frames(rng, t: int, h: int, w: int) -> np.ndarray:
    """A smooth moving scene (compresses like the sim's images) with a little noise (so lossy coding shows)."""
    yy, xx = np.mgrid[0:h, 0:w]
    out = np.empty((t, h, w, 3), np.uint8)
    for i in range(t):
        out[i] = np.stack([(xx * 255 // w + 3 * i) % 256, yy * 255 // h, np.full_like(xx, 90)], -1)
    return np.clip(out + rng.integers(0, 12, out.shape), 0, 255).astype(np.uint8)


def episode(i: int, t: int, spans=None) -> EpisodeData:
    rng = np.random.default_rng(i)
    half = t // 2
    spans = spans or [SubtaskSpan("reach", "reach the cube", 0, half), SubtaskSpan("lift", "lift the cube", half, t)]
    return EpisodeData(
        episode_id=f"Synthetic-expert-{i:06d}", task="SingleArmGrasp", source="expert", partition="library",
        instruction="pick up the red cube", subtasks=spans,
        actions=rng.normal(size=(t, 14)).astype(np.float32), proprio=rng.normal(size=(t, 14)).astype(np.float32),
        gripper_pos=rng.normal(size=(t, 2, 3)).astype(np.float32),
        images={c: frames(rng, t, h, w) for c, (h, w) in CAMS.items()}, seed=1000 + i,
    )


def packets(ds, key: str) -> list[bytes]:
    path = ds / "videos" / key / "chunk-000" / "file-000.mp4"
    with av.open(str(path)) as inp:
        return [bytes(p) for p in inp.demux(video=0) if p.pts is not None]


def decoded(ds) -> list[dict[str, np.ndarray]]:
    return [read_episode(ds, m["episode_index"], meta=m).images for m in list_episodes(ds)]


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    ds = tmp_path_factory.mktemp("src") / "ds"
    write_dataset([episode(i, t) for i, t in enumerate(LENGTHS)], ds)
    return ds


def test_export_of_a_dataset_copies_its_packets(source, tmp_path):
    out = tmp_path / "copy"
    assert cli(["data", "export", "--src", str(source), "--out", str(out), "--json"]) == 0
    for cam in CAMS:
        assert packets(out, image_key(cam)) == packets(source, image_key(cam))  # the same bytes, in order
    for a, b in zip(decoded(source), decoded(out), strict=True):
        for cam in CAMS:
            np.testing.assert_array_equal(a[cam], b[cam])  # bit-identical frames
    again = tmp_path / "copy-of-copy"
    write_dataset(export_episodes(out), again)
    for a, b in zip(decoded(source), decoded(again), strict=True):
        assert all(np.array_equal(a[c], b[c]) for c in CAMS)


def test_image_stats_describe_the_decoded_frames(source, tmp_path):
    stats = json.loads((source / "meta/stats.json").read_text())
    eps = decoded(source)
    for cam in CAMS:
        got = stats[image_key(cam)]
        # the frames a reader decodes, not the ones before the encode (they differ: the codec is lossy)
        truth = np.concatenate([e[cam] for e in eps]).reshape(-1, 3).astype(np.float64) / 255.0
        np.testing.assert_allclose(np.asarray(got["min"]).ravel(), truth.min(0), atol=1e-9)
        np.testing.assert_allclose(np.asarray(got["max"]).ravel(), truth.max(0), atol=1e-9)
        per_episode = [image_stats(e[cam]) for e in eps]
        np.testing.assert_allclose(np.asarray(got["mean"]).ravel(),
                                   np.average([s["mean"].ravel() for s in per_episode], axis=0,
                                              weights=[s["count"][0] for s in per_episode]), rtol=1e-9)
    raw = np.concatenate([episode(i, t).images["overhead"] for i, t in enumerate(LENGTHS)])
    assert np.abs(raw.astype(int) - np.concatenate([e["overhead"] for e in eps]).astype(int)).max() > 0
    rows = pq.read_table(source / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    k = image_key("overhead")
    np.testing.assert_allclose(np.asarray(rows[1][f"stats/{k}/mean"]).ravel(),
                               image_stats(eps[1]["overhead"])["mean"].ravel(), rtol=1e-12)


def test_a_stream_from_other_encoder_settings_is_reencoded_once(tmp_path):
    other = tmp_path / "crf30"
    write_dataset([episode(i, t) for i, t in enumerate(LENGTHS[:2])], other, video=VideoConfig(crf=30))
    items = list(export_episodes(other))
    assert all(isinstance(e, EpisodeData) for e in items)  # decoded: its packets cannot share our stream
    out = tmp_path / "out"
    write_dataset(export_episodes(other), out)
    for a, b in zip(decoded(other), decoded(out), strict=True):  # one more generation, close to the first
        assert 0 < np.abs(a["overhead"].astype(int) - b["overhead"].astype(int)).mean() < 8
    fps = read_info(out)["fps"]
    for cam in CAMS:  # the output is one stream of our settings, so a later export of it copies
        mp4 = out / "videos" / image_key(cam) / "chunk-000" / "file-000.mp4"
        assert stream_matches(mp4, VideoConfig(), fps) and not stream_matches(
            other / "videos" / image_key(cam) / "chunk-000" / "file-000.mp4", VideoConfig(), fps)


def test_extract_refuses_a_range_that_does_not_start_on_a_key_frame(source, tmp_path):
    src = source / "videos" / image_key("overhead") / "chunk-000" / "file-000.mp4"
    with av.open(str(src)) as inp:
        s = inp.streams.video[0]
        flags = [bool(p.is_keyframe) for p in inp.demux(s) if p.pts is not None]
    first = flags.index(False)  # a frame that needs the ones before it
    with pytest.raises(ValueError, match="key frame"):
        extract_episode(src, first / 50, (first + 5) / 50, 50, tmp_path / "x.mp4")
    assert extract_episode(src, 0, 10 / 50, 50, tmp_path / "y.mp4") == 10


def test_library_reimport_and_export_keep_the_frames(source, tmp_path):
    """An exported dataset imported into a library (episodes pointing into it, as ``icivla library build`` adds
    them) and exported from there: the same frames, with the library's labels."""
    out = tmp_path / "export1"
    write_dataset(export_episodes(source), out)
    eps = [read_episode(out, m["episode_index"], meta=m) for m in list_episodes(out)]
    data = tmp_path / "data"
    write_builder_files(data, eps)
    lib = Library(LibraryConfig(data_dir=data))
    for m, ep in zip(list_episodes(out), eps):
        lib.add_episode(ep, dataset_path=str(out), episode_index=m["episode_index"])
    lib.relabel(eps[1].episode_id, {0: {"instruction": "reach it"}})
    path, ids = lib.export_lerobot(tmp_path / "export2")
    for cam in CAMS:
        assert packets(path, image_key(cam)) == packets(source, image_key(cam))
    for a, b in zip(decoded(source), decoded(path), strict=True):
        assert all(np.array_equal(a[c], b[c]) for c in CAMS)
    assert read_episode(path, 1, images=False).subtasks[0].instruction == "reach it"


def lerobot_subtask_texts(ds) -> list[str]:
    """What LeRobot 0.4.4 returns as ``item["subtask"]`` for every frame: ``meta.subtasks.iloc[idx].name``, where
    ``meta.subtasks`` is ``pd.read_parquet(meta/subtasks.parquet)`` (indexed by the subtask text, rows in file
    order) — positional, so -1 is the last row."""
    sub = pq.read_table(ds / SUBTASKS_PATH)
    assert json.loads(sub.schema.metadata[b"pandas"])["index_columns"] == ["subtask"]
    rows = sub.column("subtask").to_pylist()  # iloc order = file order
    idx = pq.read_table(ds / "data/chunk-000/file-000.parquet").column("subtask_index").to_pylist()
    return [rows[i] for i in idx]


def test_frames_outside_every_subtask_map_to_none(tmp_path):
    t = 30
    gaps = episode(7, t, [SubtaskSpan("reach", "reach the cube", 5, 12), SubtaskSpan("lift", "lift the cube", 18, 26)])
    full = episode(8, 20)
    ds = tmp_path / "gaps"
    write_dataset([full, gaps], ds)
    texts = lerobot_subtask_texts(ds)
    expect = [("reach the cube" if i < 10 else "lift the cube") for i in range(20)]
    expect += [NO_SUBTASK] * 5 + ["reach the cube"] * 7 + [NO_SUBTASK] * 6 + ["lift the cube"] * 8 + [NO_SUBTASK] * 4
    assert texts == expect
    idx = pq.read_table(ds / "data/chunk-000/file-000.parquet").column("subtask_index").to_pylist()
    assert min(idx) >= 0  # never -1
    assert read_info(ds)["features"]["subtask_index"]["dtype"] == "int64"

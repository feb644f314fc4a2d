"""Micro-demonstrations from a rendered expert episode: windows inside their subtask, counts by the formula,
waypoints in [0, 1], text decoding back to the raw chunk within the bin error, JPEGs, padding past the end;
workspace bounds JSON and clipping."""

from __future__ import annotations

import math

import numpy as np
import pytest

from backend.library.images import decode_image
from backend.library.microdemo import MicroDemoBuilder, MicroDemoConfig, window_starts
from backend.library.schema import EpisodeData, SubtaskSpan
from models.normalization import NormStats, WorkspaceBounds
from sim import EnvConfig, make_env
from sim.experts.runner import run_expert


@pytest.fixture(scope="module")
def episode():
    env = make_env("SingleArmGrasp", EnvConfig())  # renders the three cameras
    rec = run_expert(env, 5, record_images=True)
    env.close()
    assert rec.success
    return EpisodeData.from_record(rec, "SingleArmGrasp-expert-000005", "library")


@pytest.fixture(scope="module")
def built(episode):
    stats = NormStats.fit([episode.actions], [episode.proprio])
    bounds = WorkspaceBounds.fit([episode.gripper_pos], margin=0.0)
    builder = MicroDemoBuilder(MicroDemoConfig(stride=7), stats, bounds)
    return builder, builder.from_episode(episode)


def test_counts_and_windows_inside_their_subtask(episode, built):
    builder, demos = built
    assert len(demos) == sum(math.ceil((s.end - s.start) / 7) for s in episode.subtasks)
    for d in demos:
        span = episode.subtasks[d.subtask_index]
        assert span.start <= d.start < span.end and (d.start - span.start) % 7 == 0
        assert d.subtask_name == span.name and d.subtask_instruction == span.instruction
        assert d.global_instruction == episode.instruction and d.demo_id == f"{episode.episode_id}/{d.subtask_index}/{d.start}"
        assert 0.0 <= d.phase <= 1.0
        np.testing.assert_array_equal(d.proprio, episode.proprio[d.start])
    firsts = [d for d in demos if d.start == episode.subtasks[d.subtask_index].start]
    assert len(firsts) == len(episode.subtasks) and all(d.phase == 0.0 for d in firsts)
    assert window_starts(SubtaskSpan("a", "b", 3, 13), 5) == [3, 8]


def test_chunks_waypoints_and_text(episode, built):
    builder, demos = built
    k, r = builder.config.k, builder.config.rate
    half = builder.codec.bin_width() / 2 + 1e-6
    for d in demos:
        assert d.actions.shape == (k, 14) and d.waypoints.shape == (k, 2, 3)
        assert d.waypoints.min() >= 0.0 and d.waypoints.max() <= 1.0
        res = builder.codec.decode_actions(d.action_text)
        assert res.exact and np.all(np.abs(res.actions - d.actions) <= half)
    d = demos[3]
    np.testing.assert_array_equal(d.actions, episode.actions[d.start : d.start + k * r : r])
    np.testing.assert_allclose(builder.bounds.denormalize(d.waypoints[0]), episode.gripper_pos[d.start + r], atol=1e-6)
    last = demos[-1]  # runs past the episode end: the last action and position repeat
    assert last.start + (k - 1) * r >= episode.length
    np.testing.assert_array_equal(last.actions[-1], episode.actions[-1])
    np.testing.assert_allclose(builder.bounds.denormalize(last.waypoints[-1]), episode.gripper_pos[-1], atol=1e-6)


def test_images_are_small_jpegs_of_the_window_start(episode, built):
    _, demos = built
    d = demos[5]
    assert set(d.images) == {"overhead", "wrist_left", "wrist_right"}
    for cam, data in d.images.items():
        assert data[:2] == b"\xff\xd8" and len(data) < 20_000
        img = decode_image(data)
        assert img.shape == episode.images[cam][d.start].shape
        assert np.abs(img.astype(int) - episode.images[cam][d.start]).mean() < 12  # lossy but the same picture


def test_segmenter_spans_and_bad_spans(episode, built):
    builder, _ = built
    spans = [SubtaskSpan("reach_cube", "x", 0, 60), SubtaskSpan("lift_cube", "y", 60, episode.length)]
    assert len(builder.from_episode(episode, spans)) == math.ceil(60 / 7) + math.ceil((episode.length - 60) / 7)
    with pytest.raises(ValueError, match="outside"):
        builder.from_episode(episode, [SubtaskSpan("a", "b", 0, episode.length + 1)])
    with pytest.raises(ValueError, match="stride"):
        MicroDemoConfig(stride=0)


def test_workspace_bounds(episode, tmp_path):
    b = WorkspaceBounds.fit([episode.gripper_pos], margin=0.02, meta={"partition": "library"})
    b.save(tmp_path / "ws.json")
    back = WorkspaceBounds.load(tmp_path / "ws.json")
    np.testing.assert_array_equal(back.low, b.low)
    assert back.meta == {"partition": "library"}
    p = episode.gripper_pos[10]
    np.testing.assert_allclose(back.denormalize(back.normalize(p)), p, atol=1e-6)
    out = back.normalize(np.array([[10.0, -10.0, 0.1]]))
    assert out[0, 0] == 1.0 and out[0, 1] == 0.0
    with pytest.raises(ValueError, match="exceed"):
        WorkspaceBounds([0, 0, 0], [1, 0, 1])


def test_cameras_at_10hz_hold_the_fresh_frame_and_windows_start_on_it(episode, built):
    """The same seed recorded with the cameras rendered every 5th step only (as ``data generate`` does): the same
    actions, the same images on the refreshed frames, the last refreshed image held in between; its windows start
    on refreshed frames, so a window's images come from its own start."""
    env = make_env("SingleArmGrasp", EnvConfig(render=False))
    rec = run_expert(env, 5, record_images=True, camera_every=5)
    env.close()
    slow = EpisodeData.from_record(rec, "SingleArmGrasp-expert-000005", "library")
    assert slow.camera_every == 5 and np.array_equal(slow.actions, episode.actions)
    for cam, frames in slow.images.items():
        assert len(frames) == slow.length
        t = np.arange(slow.length)
        np.testing.assert_array_equal(frames, episode.images[cam][t - t % 5])
    builder, _ = built
    demos = builder.from_episode(slow)
    assert demos and all(d.start % 5 == 0 for d in demos)
    for d in demos:
        np.testing.assert_array_equal(d.proprio, slow.proprio[d.start])
    assert window_starts(SubtaskSpan("a", "b", 3, 24), 7, camera_every=5) == [5, 10, 20]  # 3, 10, 17 moved up
    assert window_starts(SubtaskSpan("a", "b", 6, 9), 7, camera_every=5) == [6]  # no refreshed frame inside

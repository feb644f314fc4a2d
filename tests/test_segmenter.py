"""Segmenter: on scripted episodes (with and without noise) every proposed boundary lies within ±5 steps of the
expert's; templates come from the task; spans tile the episode; degenerate input falls back, never crashes."""

from __future__ import annotations

import numpy as np
import pytest

from backend.library.schema import EpisodeData
from backend.library.segmenter import (
    SegmenterConfig,
    arm_of,
    boundary_scores,
    match_boundaries,
    segment,
    segment_detailed,
    subtask_templates,
)
from sim import EnvConfig, make_env
from sim.experts.runner import NoiseConfig, run_expert

TOLERANCE = 5


def _episode(task: str, seed: int, joint_std: float = 0.0) -> EpisodeData:
    env = make_env(task, EnvConfig(render=False))
    rec = run_expert(env, seed, NoiseConfig(joint_std=joint_std))
    env.close()
    assert rec.success, rec.failure
    return EpisodeData.from_record(rec, f"{task}-{seed}", "library", source="expert")


def _check(ep: EpisodeData, templates):
    seg = segment_detailed(ep, templates)
    assert [s.name for s in seg.spans] == [t[0] for t in templates]
    assert seg.spans[0].start == 0 and seg.spans[-1].end == ep.length
    assert all(a.end == b.start and a.start < a.end for a, b in zip(seg.spans, seg.spans[1:]))
    true = [s.start for s in ep.subtasks[1:]]
    errors = [p - t for p, t in zip(seg.boundaries, true)]
    assert all(abs(e) <= TOLERANCE for e in errors), f"{ep.task}: errors {errors}, cues {seg.cues}"
    assert not any(c.rule.startswith("fallback") for c in seg.cues), seg.cues


# reach/grasp (SingleArmGrasp), place (SortCubes), grasp/bring/receive (Handover), open/place_in (DrawerPlace)
@pytest.mark.parametrize("task,seed,noise", [
    ("SingleArmGrasp", 21, 0.0), ("SingleArmGrasp", 22, 0.02), ("SortCubes", 21, 0.02), ("Handover", 21, 0.0),
    ("DrawerPlace", 21, 0.02),
])
def test_boundaries_match_the_expert(task, seed, noise):
    ep = _episode(task, seed, noise)
    templates = subtask_templates(task, seed)
    assert templates == [(s.name, s.instruction) for s in ep.subtasks], "templates are the reset's subtasks"
    _check(ep, templates)


def test_without_arm_names_in_the_instructions():
    ep = _episode("SortCubes", 23)
    _check(ep, [(s.name, "do it") for s in ep.subtasks])


def test_degenerate_episodes_fall_back_to_valid_spans():
    t = 40
    ep = EpisodeData("x", "SingleArmGrasp", "teleop", "library", "pick", [], np.ones((t, 14), np.float32),
                     np.ones((t, 14), np.float32), np.zeros((t, 2, 3), np.float32), {})
    spans = segment(ep, [("reach_cube", "a"), ("grasp_cube", "b"), ("lift_cube", "c")])
    assert [(s.start, s.end) for s in spans] == [(0, 13), (13, 26), (26, 40)]  # no cue: an even split
    with pytest.raises(ValueError, match="cannot hold"):
        segment(ep, [(str(i), "") for i in range(41)])
    with pytest.raises(ValueError, match="at least one"):
        segment(ep, [])


def test_arm_parsing_and_scores():
    assert arm_of("grasp the left end of the bar with the right gripper") == "right"
    assert arm_of("lift the block to the middle") is None
    assert arm_of("hand it from the left gripper to the right gripper") is None
    assert match_boundaries([10, 50, 90], [12, 58, 91], 5) == 2
    assert match_boundaries([10, 11], [10], 5) == 1  # one-to-one
    s = boundary_scores(2, 3, 4)
    assert s["precision"] == pytest.approx(2 / 3) and s["recall"] == 0.5 and s["f1"] == pytest.approx(4 / 7)
    assert SegmenterConfig().kind("place_in_drawer") == "place_in" and SegmenterConfig().kind("wave") == "other"
    with pytest.raises(ValueError, match="command_threshold"):
        SegmenterConfig(command_threshold=1.5)

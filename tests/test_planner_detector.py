"""The visual completion detector and ``VisualTracker``: a baby detector trained on two real recorded episodes
learns the boundary; in the real sim the tracker advances exactly when the detector (through its gate) fires and
not before, never reading ``info``; a saved detector reloads to identical outputs; a corrupt checkpoint is a clear
error; a rollout configured with the visual tracker says ``oracle_subtask: false``."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from backend.runtime.rollout.config import RolloutConfig
from backend.runtime.rollout.observation import policy_observation
from backend.runtime.rollout.rollout import Rollout, run_rollout
from backend.runtime.rollout.tracker import make_tracker
from backend.runtime.rollout.visual_tracker import VisualTracker
from library_fixtures import cache_dir, cached_episode
from models.planner.checkpoint import load_detector, read_detector_provenance, save_detector
from models.planner.configuration_detector import DetectorConfig, DetectorTrainConfig, GateConfig
from models.planner.data import CompletionData
from models.planner.detector import CompletionDetector
from models.planner.errors import DetectorCheckpointError
from models.planner.evaluate import boundary_report, episode_probabilities
from models.planner.gate import CompletionGate, replay
from models.planner.train import train_detector, validate
from rollout_fixtures import Untouchable
from sim import EnvConfig, make_env

GATE = GateConfig(threshold=0.5, consecutive=2, min_dwell=10, every=5)


@pytest.fixture(scope="module")
def trained(pytestconfig, tmp_path_factory):
    torch.set_num_threads(1)
    d = cache_dir(pytestconfig, tmp_path_factory)
    episodes = [cached_episode(d, s) for s in (0, 1)]
    cfg = DetectorConfig.baby()
    data = CompletionData.from_episodes(episodes, cfg, every=5)
    det = CompletionDetector.create(cfg, *data.proprio_stats())
    before = validate(det, data)
    hist = train_detector(det, data, data, DetectorTrainConfig(steps=300, batch_size=32, lr=3e-3, eval_every=100,
                                                               shift_px=1, threads=1))
    return det, data, before, hist


def test_samples_ask_current_previous_and_next_subtask(trained):
    _, data, _, _ = trained
    e = data.episodes[0]
    spans = e["subtasks"]
    a, b = e["rows"]
    first_row_of_span1 = a + int(np.argmax(data.row_frame[a:b] >= spans[1]["start"]))
    qs = {(data.instructions[i], data.labels[i]) for i in np.flatnonzero(data.samples == first_row_of_span1)}
    assert qs == {(spans[1]["instruction"], 0.0), (spans[0]["instruction"], 1.0), (spans[2]["instruction"], 0.0)}


def test_detector_learns_the_boundary(trained):
    det, data, before, hist = trained
    assert hist["best"]["loss"] < 0.6 * before["loss"]
    assert hist["best"]["accuracy"] > 0.85
    # p(first subtask complete) is low before its end and high after, on a training episode
    frames, p = episode_probabilities(det, data)[0]
    end = data.episodes[0]["subtasks"][0]["end"]
    assert p[frames < end - 10, 0].mean() < 0.3 and p[frames >= end + 10, 0].mean() > 0.7
    rep = boundary_report(data, episode_probabilities(det, data), GATE)["overall"]
    assert rep["boundaries"] == 4 and rep["missed"] == 0


def test_gate_hysteresis():
    g = CompletionGate(GateConfig(threshold=0.5, consecutive=2, min_dwell=10, every=5))
    assert [g.update(p, t) for p, t in [(0.9, 0), (0.1, 5), (0.9, 10), (0.9, 15)]] == [False, False, False, True]
    g.reset()
    assert not g.update(0.9, 0) and not g.update(0.9, 5)  # two above threshold, but only 5 steps in the subtask
    assert g.update(0.9, 10)
    probs = np.array([[0.1, 0.0], [0.9, 0.0], [0.9, 0.2], [0.9, 0.9], [0.0, 0.9], [0.0, 0.9]])
    assert replay(np.arange(6) * 5, probs, GateConfig(consecutive=2, min_dwell=0)) == [10, 20]


def _gate_advances(history, gate: GateConfig) -> list[int]:
    """The steps an independent reading of the gate's rule advances at, from the tracker's own evaluations."""
    out, streak, start, current = [], 0, 0, 0
    for step, j, p in history:
        assert j == current, "the tracker asked about a subtask other than its current one"
        streak = streak + 1 if p > gate.threshold else 0
        if streak >= gate.consecutive and step - start >= gate.min_dwell:
            out.append(step)
            streak, start, current = 0, step, current + 1
    return out


def test_visual_tracker_advances_when_the_detector_fires_in_the_sim(trained):
    """Real sim, the scripted expert at the wheel: the tracker reads only images + proprio (``info`` is
    untouchable), asks the detector every 5 steps, and advances exactly where the gate's rule says."""
    from sim.experts.runner import run_expert

    det = trained[0]
    env = make_env("SingleArmGrasp", EnvConfig())
    tracker = VisualTracker(det, GATE)
    seen: list[int] = []

    def on_step(t, obs, info):
        if t == 0:
            tracker.reset(env.instruction, [s.instruction for s in env.episode.subtasks])
        state = tracker.update(policy_observation(obs, env.instruction, ""), Untouchable())
        seen.append(state.index)

    try:
        rec = run_expert(env, 0, on_step=on_step)
    finally:
        env.close()
    assert rec.success
    assert tracker.advances == _gate_advances(tracker.history, GATE)
    assert tracker.advances, "the detector never fired"
    # not before: the index is 0 until the first advance, and never jumps by more than one
    assert all(i == 0 for i in seen[:tracker.advances[0]]) and max(np.diff(seen)) <= 1
    # learning reached the loop: on this (training) seed the first advance is near the recorded boundary
    assert abs(tracker.advances[0] - rec.subtasks[0]["end"]) <= 25


def test_saved_detector_reloads_identically(trained, tmp_path):
    det, data, _, _ = trained
    path = save_detector(det, tmp_path / "det.safetensors", provenance={"gate": GATE.to_dict(), "seeds": {"init": 0}})
    again = load_detector(path)
    assert again.config == det.config
    imgs, prop, instr, _ = data.batch(np.arange(40))
    np.testing.assert_array_equal(det.probabilities(imgs, prop, instr), again.probabilities(imgs, prop, instr))
    assert read_detector_provenance(path)["gate"] == GATE.to_dict()
    tracker = make_tracker(RolloutConfig(tracker="visual", tracker_checkpoint=str(path)))
    assert isinstance(tracker, VisualTracker) and tracker.oracle is False and tracker.gate_config == GATE
    # a rollout's own gate overrides the stored one (fields left out: GateConfig's defaults)
    tracker = make_tracker(RolloutConfig(tracker="visual", tracker_checkpoint=str(path),
                                         gate={"threshold": 0.8, "consecutive": 3}))
    assert tracker.gate_config == GateConfig(threshold=0.8, consecutive=3)


def test_corrupt_checkpoint_is_a_clear_error(trained, tmp_path):
    det = trained[0]
    good = save_detector(det, tmp_path / "good.safetensors")
    with pytest.raises(DetectorCheckpointError, match="no completion-detector checkpoint"):
        load_detector(tmp_path / "missing.safetensors")
    junk = tmp_path / "junk.safetensors"
    junk.write_bytes(b"\x00garbage" * 50)
    with pytest.raises(DetectorCheckpointError, match="not a readable safetensors"):
        load_detector(junk)
    cut = tmp_path / "cut.safetensors"
    cut.write_bytes(good.read_bytes()[:-300])
    with pytest.raises(DetectorCheckpointError):
        load_detector(cut)
    from safetensors.torch import save_file

    other = tmp_path / "other.safetensors"
    save_file({"w": torch.zeros(2)}, str(other), metadata={"format": "something-else"})
    with pytest.raises(DetectorCheckpointError, match="format"):
        load_detector(other)
    with pytest.raises(DetectorCheckpointError):
        VisualTracker.from_checkpoint(junk)


def test_rollout_config_tracker_choice():
    with pytest.raises(ValueError, match="tracker_checkpoint"):
        RolloutConfig(tracker="visual")
    with pytest.raises(ValueError, match="tracker must be one of"):
        RolloutConfig(tracker="psychic")
    assert make_tracker(RolloutConfig()).oracle is True
    with pytest.raises(ValueError, match="gate is only read by tracker 'visual'"):
        RolloutConfig(gate={"threshold": 0.8})
    with pytest.raises(ValueError, match="threshold must be in"):
        RolloutConfig(tracker="visual", tracker_checkpoint="d.safetensors", gate={"threshold": 1.5})
    with pytest.raises(ValueError, match="unexpected keyword"):
        RolloutConfig(tracker="visual", tracker_checkpoint="d.safetensors", gate={"treshold": 0.8})


class ExpertPolicy:
    """The sim's scripted expert as a chunk policy (one label a chunk): drives a real episode to success so the
    rollout's tracker bookkeeping is exercised end to end."""

    chunk_rate, uses_context, name = 1, False, "expert"

    def __init__(self, env):
        self.env = env

    def reset(self):
        self.expert = None  # the env's episode is drawn after the rollout first resets its policy

    def infer(self, observation, demos=()):
        from sim.experts import make_expert

        self.expert = self.expert or make_expert(self.env)
        return {"actions": np.asarray([self.expert.act()])}


def test_rollout_with_the_visual_tracker_is_not_oracle(trained):
    env = make_env("SingleArmGrasp", EnvConfig())
    tracker = VisualTracker(trained[0], GATE)
    try:
        result = run_rollout(env, 0, Rollout(ExpertPolicy(env), None, tracker, RolloutConfig(n_context=0)))
    finally:
        env.close()
    assert result.success and result.oracle_subtask is False
    assert tracker.advances and tracker.history


class _TableDetector:
    """p(subtask complete) read from a table per evaluation: the gate's logic under test, not a detector."""

    def __init__(self, table: dict[str, list[float]]):
        self.table, self.calls = table, {k: 0 for k in table}

    def probability(self, observation, instruction):
        i = self.calls[instruction]
        self.calls[instruction] += 1
        return self.table[instruction][min(i, len(self.table[instruction]) - 1)]


def test_visual_tracker_falls_back_when_the_previous_subtask_comes_undone():
    """fall_back > 0: once on subtask 1, the tracker also asks about subtask 0 and goes back to it after
    ``fall_back_consecutive`` evaluations below ``fall_back`` (and ``min_dwell`` steps); after the last subtask the
    last one is checked; fall_back = 0 never goes back."""
    obs = {"images": {"overhead": np.zeros((2, 2, 3), np.uint8)}}
    gate = GateConfig(threshold=0.5, consecutive=1, min_dwell=10, every=5, fall_back=0.2, fall_back_consecutive=2)

    def run(g, table, steps):
        tracker = VisualTracker(_TableDetector(table), g)
        tracker.reset("pick it", ["reach", "grasp"])
        return [tracker.update(obs, Untouchable()).index for _ in range(steps)], tracker

    # reach completes at the 3rd evaluation (step 10); "reach complete?" then reads high, high, low, low: back at
    # the second low one (step 30); "reach" reads high again, forward once min_dwell has passed (step 40)
    table = {"reach": [0.0, 0.0, 0.9, 0.9, 0.9, 0.1, 0.1, 0.9], "grasp": [0.0]}
    seen, tr = run(gate, table, 45)
    assert tr.advances == [10, 40] and tr.fallbacks == [30]
    assert seen[10] == 1 and seen[29] == 1 and seen[30] == 0 and seen[39] == 0 and seen[40] == 1
    # the same table with fall_back off: it never goes back
    seen, tr = run(replace(gate, fall_back=0.0), table, 40)
    assert tr.fallbacks == [] and min(seen[10:]) == 1
    # one low reading is not enough (fall_back_consecutive = 2)
    seen, tr = run(gate, {"reach": [0.0, 0.0, 0.9, 0.9, 0.1, 0.9, 0.1, 0.9, 0.9], "grasp": [0.0]}, 45)
    assert tr.fallbacks == [] and min(seen[10:]) == 1
    # after the last subtask: "grasp complete?" turns low twice → back on grasp
    seen, tr = run(gate, {"reach": [0.0, 0.9], "grasp": [0.9, 0.9, 0.9, 0.1, 0.1, 0.0]}, 40)
    assert tr.advances[:2] == [10, 20] and seen[20] == 2 and 1 in seen[21:] and tr.fallbacks
    with pytest.raises(ValueError, match="fall_back"):
        GateConfig(threshold=0.3, fall_back=0.3)

"""The goal localiser: trained on hindsight goals it finds a thing from the pixels and keeps a still arm where it is
(relative targets + proprio); its checkpoint round-trips; the evaluation refuses it where it is not used."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from models.policy.action_frame import gripper_positions
from models.policy.configuration_policy import PolicyConfig
from models.policy.data import WindowCache
from models.policy.goal_localizer import GoalLocalizer, LocalizerConfig, train_localizer
from models.policy.vision_pretrain import GoalTargets, VisionPretrainConfig, predict_goals

torch.set_num_threads(1)
SIZES = {"overhead": (32, 24), "wrist_left": (16, 12), "wrist_right": (16, 12)}


def _cache(n: int, seed: int) -> WindowCache:
    """The overhead image shows a white 4x4 square at a random place: the left gripper's goal is that place (on a
    made-up table); the right arm's goal is wherever the right gripper is (random joints: it does not move)."""
    rng = np.random.default_rng(seed)
    images = {cam: np.full((n, h, w, 3), 90, np.uint8) for cam, (w, h) in SIZES.items()}
    w, h = SIZES["overhead"]
    proprio = rng.uniform(-0.3, 0.3, (n, 14)).astype(np.float32)
    goal = gripper_positions(proprio).astype(np.float32)
    for i, (u, v) in enumerate(rng.uniform(0, 1, (n, 2))):
        x, y = int(u * (w - 4)), int(v * (h - 4))
        images["overhead"][i, y:y + 4, x:x + 4] = 255
        goal[i, 0] = (0.3 * u, 0.2 * v, 0.1)
    text = {"subtask_instruction": ["reach the square"] * n, "global_instruction": ["reach"] * n,
            "episode_id": [f"{seed}-{i}" for i in range(n)]}
    return WindowCache(text, np.zeros(n, np.int32), np.full(n, 0.5, np.float32), proprio,
                       np.zeros((n, 2, 14), np.float32), images, {}, None, goal)


def _obs(cache: WindowCache, i: int) -> dict:
    return {"images": {c: cache.images[c][i] for c in SIZES}, "proprio": cache.proprio[i].astype(np.float64),
            "instruction": "reach", "subtask_instruction": cache.subtask_instruction[i]}


@pytest.fixture(scope="module")
def trained():
    cfg = LocalizerConfig(tower=replace(PolicyConfig.baby(), image_sizes=SIZES),
                          train=VisionPretrainConfig(steps=300, batch_size=32, lr=3e-3, eval_every=150))
    train_c, val_c = _cache(256, 0), _cache(64, 1)
    loc, report = train_localizer(train_c, val_c, cfg, progress=False)
    return loc, report, val_c


def test_it_learns_the_square_and_keeps_the_still_arm_in_place(trained):
    loc, report, val_c = trained
    assert report["val_mean_goal_error_cm"] > 8.0  # the mean goal is ~10 cm off on this table
    assert report["val_goal_error_cm"] < 0.35 * report["val_mean_goal_error_cm"], report
    pred = predict_goals(loc.tower, loc.head, val_c, np.arange(len(val_c)), loc.targets)
    right = np.linalg.norm(pred[:, 1] - val_c.goal[:, 1], axis=-1)
    spread = np.linalg.norm(val_c.goal[:, 1] - val_c.goal[:, 1].mean(0), axis=-1)
    assert np.median(spread) > 0.02  # the right gripper is in a different place in every window ...
    assert np.median(right) < 0.005, np.median(right)  # ... and is predicted to stay there


def test_estimate_from_an_observation_is_the_cache_path_and_survives_a_round_trip(trained, tmp_path):
    loc, _, val_c = trained
    rows = np.arange(4)
    batch = predict_goals(loc.tower, loc.head, val_c, rows, loc.targets)
    one = np.stack([loc.estimate(_obs(val_c, i)) for i in rows])
    np.testing.assert_allclose(one, batch, atol=1e-5)
    loc.save(tmp_path / "loc", {"command": "test"})
    back = GoalLocalizer.from_checkpoint(tmp_path / "loc")
    np.testing.assert_allclose(np.stack([back.estimate(_obs(val_c, i)) for i in rows]), one, atol=1e-6)
    assert back.knows("reach the square") and not back.knows("open the drawer")
    assert back.estimate(_obs(val_c, 0) | {"subtask_instruction": "open the drawer"}).shape == (2, 3)
    with pytest.raises(ValueError, match="lacks"):
        back.estimate({"images": {}, "proprio": np.zeros(14)})
    with pytest.raises(ValueError, match="proprio"):
        back.estimate(_obs(val_c, 0) | {"proprio": np.zeros(3)})


def test_a_policy_checkpoint_or_a_torn_one_is_refused(tmp_path):
    from models.policy.checkpoint import CheckpointError

    cfg = LocalizerConfig(tower=replace(PolicyConfig.baby(), image_sizes=SIZES))
    loc = GoalLocalizer(cfg, GoalTargets(["a"], np.zeros(6), np.ones(6), True))
    loc.save(tmp_path / "loc", {})
    (tmp_path / "loc" / "model.safetensors").write_bytes(b"torn")
    with pytest.raises(CheckpointError, match="corrupt"):
        GoalLocalizer.from_checkpoint(tmp_path / "loc")
    from models.policy import checkpoint

    ck = checkpoint.save(tmp_path / "policy", torch.nn.Linear(2, 2), {}, {})  # the policy's format ...
    assert checkpoint.read_config(ck)["format"] == checkpoint.FORMAT
    with pytest.raises(CheckpointError, match="icivla-goal-localizer"):  # ... is not a localiser
        GoalLocalizer.from_checkpoint(ck)


def test_keyframe_goals_are_the_next_gripper_event_of_the_subtask():
    """One episode's subtask in six windows of eight-step chunks: the left gripper is commanded closed from window 3,
    step 2. Until then every window's left goal is where that close is commanded; after it (no further event) and
    for the right arm (none) the goal is the subtask's end."""
    from types import SimpleNamespace

    from models.policy.goal_warp import keyframe_goals, window_goals

    n, k = 6, 8
    acts = np.zeros((n, k, 14))
    acts[:, :, 6] = acts[:, :, 13] = 1.0  # both open
    acts[3, 2:, 6] = 0.0
    acts[4:, :, 6] = 0.0
    acts[:, :, 0] = np.arange(n)[:, None] * 0.1 + np.arange(k)[None] * 0.01  # a moving shoulder: positions differ
    order = np.array([2, 0, 5, 1, 4, 3])  # stored out of time order: phase says which comes first
    pool = SimpleNamespace(episode_id=np.array(["e"] * n), subtask_index=np.zeros(n, int),
                           phase=np.linspace(0, 1, n)[order], actions=acts[order])
    end = np.full((n, 2, 3), 9.0)
    g = keyframe_goals(pool, end)
    close = gripper_positions(acts[3, 2])[0]
    for row, t in enumerate(order):
        want = close if t <= 3 else end[0, 0]
        np.testing.assert_allclose(g[row, 0], want, atol=1e-9)
        np.testing.assert_allclose(g[row, 1], end[0, 1])
    with pytest.raises(ValueError, match="goal kind"):
        window_goals(pool, "elsewhere")


def test_goal_targets_round_trip_relative_and_absolute():
    rng = np.random.default_rng(0)
    proprio = rng.uniform(-0.3, 0.3, (20, 14))
    goals = gripper_positions(proprio) + rng.normal(0, 0.05, (20, 2, 3))
    for relative in (True, False):
        t = GoalTargets.fit(goals, proprio, ["x"] * 20, relative)
        np.testing.assert_allclose(t.decode(t.encode(goals, proprio), proprio), goals, atol=1e-6)
        back = GoalTargets.from_dict(t.to_dict())
        np.testing.assert_allclose(back.decode(back.encode(goals, proprio), proprio), goals, atol=1e-6)
    t = GoalTargets.fit(goals, proprio, ["b"] * 10 + ["a"] * 10, True)
    assert list(t.ids(["a", "b", "an unseen subtask"])) == [0, 1, 2]  # sorted rows, the last one for the unseen


def test_the_evaluation_takes_a_localiser_only_for_goal_replay(tmp_path):
    from backend.runtime.rollout.evaluate import EvalSpec

    with pytest.raises(ValueError, match="replay-frame goal"):
        EvalSpec(variant="nn-replay", tasks=["SingleArmGrasp"], episodes=1, goal_localizer=str(tmp_path))
    with pytest.raises(ValueError, match="goal-localizer"):
        EvalSpec(variant="nn-replay", tasks=["SingleArmGrasp"], episodes=1, replay_frame="goal",
                 goal_localizer=str(tmp_path / "missing"))
    with pytest.raises(ValueError, match="goal-localizer"):
        EvalSpec(variant="nn-replay", tasks=["SingleArmGrasp"], episodes=1, replay_frame="goal")
    cfg = LocalizerConfig(tower=replace(PolicyConfig.baby(), image_sizes=SIZES))
    GoalLocalizer(cfg, GoalTargets(["a"], np.zeros(6), np.ones(6), True)).save(tmp_path / "loc", {})
    spec = EvalSpec(variant="nn-replay", tasks=["SingleArmGrasp"], episodes=1, replay_frame="goal",
                    goal_localizer=str(tmp_path / "loc"))
    assert spec.checkpoint_dir is None

"""Vision pretraining: the image tower learns where a thing is from its hindsight goal (a policy run that pretrains
is tested in test_policy_train.py, on its real episodes)."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from models.policy.configuration_policy import PolicyConfig
from models.policy.data import WindowCache
from models.policy.modeling_vision import ImageTower
from models.policy.vision_pretrain import VisionPretrainConfig, pretrain_tower

torch.set_num_threads(1)


def _square_cache(cfg: PolicyConfig, n: int, seed: int) -> WindowCache:
    """Windows whose overhead image shows a white 4x4 square on grey at a random place; the goal of the left gripper
    is that place (in metres of a made-up table), the right gripper's goal a constant."""
    rng = np.random.default_rng(seed)
    images = {}
    for cam in cfg.cameras:
        w, h = cfg.image_sizes[cam]
        images[cam] = np.full((n, h, w, 3), 90, np.uint8)
    w, h = cfg.image_sizes["overhead"]
    xy = rng.uniform(0, 1, (n, 2))
    goal = np.zeros((n, 2, 3), np.float32)
    for i, (u, v) in enumerate(xy):
        x, y = int(u * (w - 4)), int(v * (h - 4))
        images["overhead"][i, y:y + 4, x:x + 4] = 255
        goal[i, 0] = (0.3 * u, 0.2 * v, 0.1)
        goal[i, 1] = (-0.2, 0.0, 0.3)
    text = {"subtask_instruction": ["reach the square"] * n, "global_instruction": ["reach"] * n}
    return WindowCache(text, np.zeros(n, np.int32), np.zeros(n, np.float32), np.zeros((n, 14), np.float32),
                       np.zeros((n, 2, 14), np.float32), images, {}, None, goal)


def test_pretrained_tower_locates_a_square_far_better_than_the_mean():
    cfg = replace(PolicyConfig.baby(), image_sizes={"overhead": (32, 24), "wrist_left": (16, 12),
                                                     "wrist_right": (16, 12)})
    train_c, val_c = _square_cache(cfg, 256, 0), _square_cache(cfg, 64, 1)
    torch.manual_seed(0)
    tower = ImageTower(cfg)
    before = {k: v.clone() for k, v in tower.state_dict().items()}
    rep = pretrain_tower(tower, train_c, val_c, VisionPretrainConfig(steps=300, batch_size=32, lr=3e-3,
                                                                     eval_every=100), progress=False)
    assert rep["val_mean_goal_error_cm"] > 8.0  # guessing the mean is ~10 cm off on this made-up table
    assert rep["val_goal_error_cm"] < 0.35 * rep["val_mean_goal_error_cm"], rep
    assert [h["step"] for h in rep["history"]] == [100, 200, 300]
    assert any(not torch.equal(before[k], v) for k, v in tower.state_dict().items())  # trained in place
    json.dumps(rep)  # the report goes into provenance


def test_pretraining_needs_goals_and_zero_steps_is_a_no_op():
    cfg = PolicyConfig.baby()
    c = _square_cache(cfg, 8, 0)
    no_goal = WindowCache(c.text, c.subtask_index, c.phase, c.proprio, c.actions, c.images, {}, None, None)
    tower = ImageTower(cfg)
    with pytest.raises(ValueError, match="goals"):
        pretrain_tower(tower, no_goal, None, VisionPretrainConfig(steps=5), progress=False)
    assert pretrain_tower(tower, no_goal, None, VisionPretrainConfig(steps=0), progress=False) == {"steps": 0}
    with pytest.raises(ValueError):
        VisionPretrainConfig(steps=-1)


def test_start_weight_draws_episode_starts_more_and_the_report_splits_them_out():
    """start_weight > 1 puts more episode-start windows (first subtask, phase < start_phase) into each batch, and the
    report gives their goal error apart from the rest."""
    from models.policy.vision_pretrain import start_windows

    cfg = replace(PolicyConfig.baby(), image_sizes={"overhead": (32, 24), "wrist_left": (16, 12),
                                                     "wrist_right": (16, 12)})
    train_c, val_c = _square_cache(cfg, 64, 0), _square_cache(cfg, 32, 1)
    for c in (train_c, val_c):  # an eighth of the windows are episode starts, the rest later in the first subtask
        c.phase[:] = 0.5
        c.phase[::8] = 0.0
    assert start_windows(train_c, np.arange(64), 0.05).sum() == 8
    start_images = {train_c.images["overhead"][i].tobytes() for i in range(0, 64, 8)}
    share = {}
    for weight in (1.0, 20.0):
        drawn = []
        tower = ImageTower(cfg)
        orig = tower.forward

        def spy(images, _orig=orig, _drawn=drawn):
            if images["overhead"].shape[0] == 16:  # a training batch (validation runs in batches of 128)
                _drawn += [x.permute(1, 2, 0).numpy().tobytes() in start_images for x in images["overhead"][:, 0]]
            return _orig(images)

        tower.forward = spy
        rep = pretrain_tower(tower, train_c, val_c, VisionPretrainConfig(steps=40, batch_size=16, eval_every=40,
                                                                         start_weight=weight), progress=False)
        share[weight] = np.mean(drawn)
        assert rep["n_val_start"] == 4 and "val_start_goal_error_cm" in rep and "val_start_mean_goal_error_cm" in rep
    assert share[1.0] < 0.25 and share[20.0] > 0.6, share  # expected 1/8 and 160 / 216 ≈ 0.74
    with pytest.raises(ValueError, match="start_weight"):
        VisionPretrainConfig(start_weight=0)

"""The Gymnasium environments icivla/<Task>-v0 on the real MuJoCo scene."""

from __future__ import annotations

import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import sim.gym_env
from sim import EnvConfig, InvalidActionError, UnknownTaskError
from sim.experts import make_expert
from sim.gym_env import AlohaGymEnv, env_id, register_all
from sim.tasks import REGISTRY

TASKS = sorted(REGISTRY)
BASE_TASK = "SingleArmGrasp"
# check_env recommends a [-1, 1] action box; our actions are joint targets in radians within the ctrl ranges, by design.
EXPECTED_CHECKER_WARNINGS = ("symmetric and normalized space",)


def run_checker(env) -> list[str]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    return [str(w.message) for w in caught if not any(s in str(w.message) for s in EXPECTED_CHECKER_WARNINGS)]


def test_import_sim_does_not_import_gymnasium():
    code = "import sys, sim, sim.env, sim.experts, sim.experts.runner; assert 'gymnasium' not in sys.modules, 'gym!'"
    subprocess.run([sys.executable, "-c", code], check=True)


def test_every_task_registered_and_register_all_idempotent():
    ids = {env_id(t) for t in TASKS}
    assert ids <= set(gym.registry)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # re-registering would warn "Overriding environment"
        assert set(register_all()) == ids
        assert set(register_all()) == ids
    assert gym.spec(env_id(BASE_TASK)).entry_point == "sim.gym_env:AlohaGymEnv"


def test_module_prefixed_id_imports_the_module():
    code = (
        "import gymnasium as gym; from sim import EnvConfig; "
        f"env = gym.make('sim.gym_env:{env_id(BASE_TASK)}', config=EnvConfig(render=False)); env.reset(seed=0); env.close()"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.parametrize("task", TASKS)
def test_make_reset_step_in_spaces(task):
    env = gym.make(env_id(task), render_mode="rgb_array")
    try:
        u = env.unwrapped
        assert isinstance(u, AlohaGymEnv) and u.task_name == task
        assert env.action_space.shape == (14,)
        assert set(env.observation_space.spaces) == {"images", "proprio", "gripper_pos"}
        for k, (w, h) in u.config.camera_sizes.items():
            assert env.observation_space["images"][k].shape == (h, w, 3)
        obs, info = env.reset(seed=0)
        assert obs in env.observation_space
        assert info["subtask"] and info["instruction"] and info["objects"]
        env.action_space.seed(0)
        for _ in range(10):
            obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
            assert obs in env.observation_space
            assert reward in (0.0, 1.0) and isinstance(terminated, bool) and isinstance(truncated, bool)
        frame = env.render()
        assert frame.dtype == np.uint8 and frame.shape == obs["images"]["overhead"].shape
        assert np.array_equal(frame, obs["images"]["overhead"])
    finally:
        env.close()


def test_env_checker_passes_with_render():
    env = gym.make(env_id(BASE_TASK), render_mode="rgb_array")
    try:
        assert run_checker(env) == []
    finally:
        env.close()


@pytest.mark.parametrize("task", TASKS)
def test_env_checker_passes_physics_only(task):
    env = gym.make(env_id(task), config=EnvConfig(render=False))
    try:
        assert "images" not in env.observation_space.spaces
        assert run_checker(env) == []
    finally:
        env.close()


def test_action_space_is_ctrl_range_with_normalised_gripper():
    env = gym.make(env_id(BASE_TASK), config=EnvConfig(render=False))
    try:
        m = env.unwrapped.env.model
        space = env.action_space
        joints = [i for i in range(14) if i not in (6, 13)]
        np.testing.assert_allclose(space.low[joints], m.actuator_ctrlrange[joints, 0], rtol=1e-6)
        np.testing.assert_allclose(space.high[joints], m.actuator_ctrlrange[joints, 1], rtol=1e-6)
        assert space.low[6] == space.low[13] == 0.0 and space.high[6] == space.high[13] == 1.0
        assert env.unwrapped.env.neutral_action().astype(np.float32) in space
    finally:
        env.close()


def test_reset_seed_deterministic_and_matches_core_env():
    env = gym.make(env_id(BASE_TASK), config=EnvConfig(render=False))
    try:
        obs_a, info_a = env.reset(seed=5)
        seq_a = [env.reset()[1]["episode_seed"] for _ in range(3)]
        obs_b, info_b = env.reset(seed=5)
        seq_b = [env.reset()[1]["episode_seed"] for _ in range(3)]
        assert seq_a == seq_b and len(set(seq_a)) == 3
        assert np.array_equal(obs_a["proprio"], obs_b["proprio"])
        for k in info_a["objects"]:
            assert np.array_equal(info_a["objects"][k], info_b["objects"][k])
        # reset(seed=s) draws the same episode as AlohaEnv.reset(seed=s)
        core = env.unwrapped.env.reset(seed=5)
        for k in core.objects:
            assert np.array_equal(core.objects[k], info_a["objects"][k])
        assert info_a["instruction"] == env.unwrapped.env.instruction
    finally:
        env.close()


def test_expert_through_gym_gets_reward_and_terminates():
    env = gym.make(env_id(BASE_TASK), config=EnvConfig(render=False))
    try:
        obs, info = env.reset(seed=0)
        expert = make_expert(env.unwrapped.env)
        rewards = []
        for _ in range(env.unwrapped.env.max_steps):
            obs, reward, terminated, truncated, info = env.step(expert.act())
            assert obs in env.observation_space
            rewards.append(reward)
            if terminated or truncated:
                break
        assert terminated and not truncated and info["success"]
        assert rewards[-1] == 1.0 and set(rewards[:-1]) <= {0.0}
        assert len(info["completed_at"]) == len(env.unwrapped.env.episode.subtasks)
    finally:
        env.close()


def test_truncates_at_max_steps():
    env = gym.make(env_id(BASE_TASK), config=EnvConfig(render=False, max_steps=5))
    try:
        env.reset(seed=0)
        neutral = env.unwrapped.env.neutral_action()
        flags = [env.step(neutral)[3] for _ in range(5)]
        assert flags == [False] * 4 + [True]
    finally:
        env.close()


def test_render_without_images_in_obs():
    env = gym.make(env_id(BASE_TASK), render_mode="rgb_array", config=EnvConfig(render=False))
    try:
        env.reset(seed=0)
        frame = env.render()
        w, h = EnvConfig().camera_sizes["overhead"]
        assert frame.shape == (h, w, 3) and frame.dtype == np.uint8 and frame.std() > 15
    finally:
        env.close()


def test_errors_pass_through():
    env = gym.make(env_id(BASE_TASK), config=EnvConfig(render=False))
    try:
        env.reset(seed=0)
        with pytest.raises(InvalidActionError, match="shape"):
            env.unwrapped.step(np.zeros(3))
        with pytest.raises(InvalidActionError, match="NaN"):
            env.unwrapped.step(np.full(14, np.nan))
    finally:
        env.close()
    with pytest.raises(UnknownTaskError, match=BASE_TASK):
        AlohaGymEnv("NoSuchTask")
    with pytest.raises(ValueError, match="render_mode"):
        AlohaGymEnv(BASE_TASK, render_mode="human")
    assert sim.gym_env.NAMESPACE == "icivla"

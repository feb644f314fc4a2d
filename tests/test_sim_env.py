"""AlohaEnv on the real MuJoCo scene: images, determinism, error handling, blow-up detection, experts, gravity comp."""

from __future__ import annotations

import numpy as np
import pytest

from sim import EnvConfig, InvalidActionError, PhysicsDivergedError, UnknownTaskError, list_tasks, make_env
from sim.constants import ARMS
from sim.experts import SKILLS
from sim.experts.runner import run_expert
from sim.scene import SceneConfig
from sim.tasks import REGISTRY

TASKS = sorted(REGISTRY)
BASE_TASK = "SingleArmGrasp"


@pytest.fixture(scope="module")
def render_env():
    env = make_env(BASE_TASK)  # default EnvConfig: three cameras at the default sizes
    yield env
    env.close()


def snapshot(env) -> dict:
    d = env.data
    return {
        "qpos": d.qpos.copy(), "qvel": d.qvel.copy(), "ctrl": d.ctrl.copy(), "act": d.act.copy(),
        "time": d.time, "step_count": env.step_count, "last_action": env.last_action.copy(),
        "progress_index": env.progress.index,
    }


def assert_same(a: dict, b: dict) -> None:
    for k in a:
        assert np.array_equal(a[k], b[k]), f"{k} changed"


def random_actions(env, rng: np.random.Generator, n: int) -> np.ndarray:
    """Uniform within the actuators' ctrl ranges (gripper: 0..1)."""
    lo, hi = env.model.actuator_ctrlrange.T.copy()
    lo[[6, 13]], hi[[6, 13]] = 0.0, 1.0
    return rng.uniform(lo, hi, size=(n, len(lo)))


# --- images -------------------------------------------------------------------------------------------------------
def test_default_images_have_configured_shapes_and_content(render_env):
    obs = render_env.reset(seed=0)
    sizes = EnvConfig().camera_sizes
    assert set(obs.images) == set(sizes) == {"overhead", "wrist_left", "wrist_right"}
    for k, (w, h) in sizes.items():
        img = obs.images[k]
        assert img.shape == (h, w, 3) and img.dtype == np.uint8, (k, img.shape, img.dtype)
        assert img.std() > 15, f"camera {k} looks blank (std {img.std():.1f})"
    assert obs.proprio.shape == (14,) and obs.proprio.dtype == np.float32
    assert obs.gripper_pos.shape == (2, 3)


def test_custom_sizes_and_cameras_differ():
    sizes = {"overhead": (80, 60), "wrist_left": (80, 60), "wrist_right": (80, 60)}
    env = make_env(BASE_TASK, EnvConfig(camera_sizes=sizes))
    try:
        obs = env.reset(seed=1)
        imgs = obs.images
        for k in sizes:
            assert imgs[k].shape == (60, 80, 3)
            assert imgs[k].std() > 15, f"camera {k} looks blank"
        # The two wrist cameras see mirror-image scenes at the neutral pose (mean abs diff ~4); the overhead ~30+.
        for a, b, least in [("overhead", "wrist_left", 10), ("overhead", "wrist_right", 10), ("wrist_left", "wrist_right", 1)]:
            diff = np.abs(imgs[a].astype(int) - imgs[b].astype(int)).mean()
            assert diff > least, f"cameras {a} and {b} look the same (mean abs diff {diff:.1f})"
        # The images follow the state: a moved arm changes its wrist view.
        before = imgs["wrist_left"].copy()
        a = env.neutral_action()
        a[0] += 0.5  # left waist
        for _ in range(15):
            obs, _ = env.step(a)
        assert np.abs(obs.images["wrist_left"].astype(int) - before.astype(int)).mean() > 3
    finally:
        env.close()


def test_same_seed_same_images(render_env):
    a = render_env.reset(seed=3).images
    render_env.step(render_env.neutral_action())
    b = render_env.reset(seed=3).images
    for k in a:
        assert np.array_equal(a[k], b[k]), k


# --- determinism ----------------------------------------------------------------------------------------------------
def _rollout(env, seed: int, actions: np.ndarray) -> np.ndarray:
    env.reset(seed=seed)
    qs = [env.data.qpos.copy()]
    for a in actions:
        env.step(a)
        qs.append(env.data.qpos.copy())
    return np.array(qs)


def test_same_seed_same_trajectory(physics_envs):
    env = physics_envs(BASE_TASK)
    rng = np.random.default_rng(42)
    actions = np.tile(env.neutral_action(), (30, 1))
    actions[:, :6] += rng.uniform(-0.3, 0.3, (30, 6))
    actions[:, 7:13] += rng.uniform(-0.3, 0.3, (30, 6))
    actions[:, [6, 13]] = rng.uniform(0, 1, (30, 2))
    a = _rollout(env, 7, actions)
    _rollout(env, 8, actions[::-1])  # something else in between
    b = _rollout(env, 7, actions)
    assert np.array_equal(a, b)
    fresh = make_env(BASE_TASK, EnvConfig(render=False))
    try:
        assert np.array_equal(a, _rollout(fresh, 7, actions)), "a fresh env with the same seed diverges"
    finally:
        fresh.close()
    assert not np.array_equal(a[0], a[-1]), "the actions did not move anything"


@pytest.mark.parametrize("task", TASKS)
def test_different_seeds_different_initial_object_poses(physics_envs, task):
    env = physics_envs(task)
    poses = []
    for seed in range(4):
        obs = env.reset(seed=seed)
        assert obs.objects, f"task {task} has no objects"
        poses.append(np.concatenate([obs.objects[k] for k in sorted(obs.objects)]))
    for i in range(len(poses)):
        for j in range(i + 1, len(poses)):
            assert np.abs(poses[i] - poses[j]).max() > 1e-3, f"seeds {i} and {j} drew the same object poses"
    again = env.reset(seed=0).objects
    assert np.array_equal(np.concatenate([again[k] for k in sorted(again)]), poses[0])


# --- errors -----------------------------------------------------------------------------------------------------------
def _bad_actions():
    nan = np.zeros(14)
    nan[3] = np.nan
    inf = np.zeros(14)
    inf[10] = np.inf
    ninf = np.zeros(14)
    ninf[13] = -np.inf
    return [
        pytest.param(np.zeros(13), "shape", id="too-short"),
        pytest.param(np.zeros(15), "shape", id="too-long"),
        pytest.param(np.zeros((2, 7)), "shape", id="2x7"),
        pytest.param(1.0, "shape", id="scalar"),
        pytest.param(None, "shape", id="none"),
        pytest.param(nan, "NaN or infinite values at indices [3]", id="nan"),
        pytest.param(inf, "NaN or infinite values at indices [10]", id="inf"),
        pytest.param(ninf, "NaN or infinite values at indices [13]", id="-inf"),
        pytest.param("abc", "numeric", id="string"),
        pytest.param(["a"] * 14, "numeric", id="list-of-str"),
        pytest.param({"a": 1}, "numeric", id="dict"),
    ]


@pytest.mark.parametrize("action, message", _bad_actions())
def test_bad_action_raises_and_leaves_env_usable(physics_envs, action, message):
    env = physics_envs(BASE_TASK)
    env.reset(seed=0)
    env.step(env.neutral_action())
    before = snapshot(env)
    with pytest.raises(InvalidActionError) as e:
        env.step(action)
    assert message in str(e.value), str(e.value)
    if message == "shape":
        assert "(14,)" in str(e.value)
    assert_same(before, snapshot(env))
    obs, info = env.step(env.neutral_action())
    assert info["step"] == 2 and np.all(np.isfinite(obs.proprio))


def test_unknown_task_lists_known_tasks():
    with pytest.raises(UnknownTaskError) as e:
        make_env("NoSuchTask")
    msg = str(e.value)
    assert "NoSuchTask" in msg
    for name in list_tasks():
        assert name in msg
    assert isinstance(e.value, KeyError)  # still catchable as a lookup error


def _blow_qvel(d):
    d.qvel[:] = 1e30


def _nan_qpos(d):
    d.qpos[0] = np.nan


def _fast_qvel(d):  # finite but violent: the integrator blows up within the step
    d.qvel[:] = 1e5


@pytest.mark.parametrize("inject", [_blow_qvel, _nan_qpos, _fast_qvel], ids=["huge-qvel", "nan-qpos", "fast-qvel"])
def test_physics_blowup_detected_until_reset(physics_envs, inject, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo writes MUJOCO_LOG.TXT into the working directory
    env = physics_envs(BASE_TASK)
    env.reset(seed=0)
    env.step(env.neutral_action())
    inject(env.data)
    with pytest.raises(PhysicsDivergedError, match="diverged at control step 1"):
        env.step(env.neutral_action())
    assert env.diverged
    for _ in range(2):
        with pytest.raises(PhysicsDivergedError, match="reset"):
            env.step(env.neutral_action())
    obs = env.reset(seed=0)
    assert not env.diverged
    for _ in range(5):
        obs, info = env.step(env.neutral_action())
    assert info["step"] == 5 and np.all(np.isfinite(env.data.qpos)) and np.all(np.isfinite(obs.proprio))


# --- behaviour ----------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("task", TASKS)
def test_random_actions_do_not_succeed(physics_envs, task, seed):
    env = physics_envs(task)
    env.reset(seed=seed)
    info = env.info()
    for a in random_actions(env, np.random.default_rng(seed), env.max_steps):
        _, info = env.step(a)  # must not diverge either
        if info["terminated"]:
            break
    assert not info["success"], f"{task} seed {seed}: random actions succeeded"


def test_every_task_has_an_expert():
    missing = sorted(set(REGISTRY) - set(SKILLS))
    assert not missing, f"tasks without an expert in sim.experts.SKILLS: {missing}"


@pytest.mark.parametrize("task", TASKS)
def test_expert_succeeds(physics_envs, task):
    if task not in SKILLS:
        pytest.skip(f"no expert for {task} (see test_every_task_has_an_expert)")
    env = physics_envs(task)
    rec = run_expert(env, seed=0)
    assert rec.success, f"{task} expert failed on seed 0: failure={rec.failure}, steps={rec.steps}, {rec.subtasks}"
    assert rec.steps < env.max_steps


def _hold_neutral_drift(env, steps=100) -> np.ndarray:
    env.reset(seed=0)
    p0 = np.stack([env.state.gripper_pos(a) for a in ARMS])
    drift = np.zeros(len(ARMS))
    for _ in range(steps):
        env.step(env.neutral_action())
        p = np.stack([env.state.gripper_pos(a) for a in ARMS])
        drift = np.maximum(drift, np.linalg.norm(p - p0, axis=1))
    return drift


def test_gravity_compensation_holds_neutral_pose(physics_envs):
    drift = _hold_neutral_drift(physics_envs(BASE_TASK))
    assert np.all(drift < 0.003), f"gripper sites drifted {drift * 1000} mm holding the neutral pose"
    # The check can fail: without gravity compensation the servos sag by about a centimetre.
    sag = make_env(BASE_TASK, EnvConfig(render=False, scene=SceneConfig(gravcomp=False)))
    try:
        assert np.all(_hold_neutral_drift(sag) > 0.003)
    finally:
        sag.close()

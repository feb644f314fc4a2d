"""Gymnasium environments for every registered task: ``icivla/<TaskName>-v0``.

    import gymnasium as gym
    import sim.gym_env  # registers icivla/<TaskName>-v0 for every name in sim.tasks.REGISTRY
    env = gym.make("icivla/SingleArmGrasp-v0", render_mode="rgb_array")
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())

Without the import, ``gym.make("sim.gym_env:icivla/SingleArmGrasp-v0")`` imports this module first.

Observation: Dict ``images`` (Dict camera key → Box uint8 (H, W, 3), present when ``EnvConfig.render``), ``proprio``
Box (14,) float32 (per arm 6 joint angles [rad] + gripper opening 0..1), ``gripper_pos`` Box (2, 3) float32 (gripper
sites in the robot base frame [m], rows left, right). Action: Box (14,) float32, per arm 6 joint targets within the
actuators' ctrl ranges [rad] + gripper opening 0 (closed) .. 1 (open). Reward 1.0 on success, else 0.0; the episode
terminates on success or failure (an ordered subtask completed out of turn) and truncates at the step limit. ``info``
carries the subtask progress of :meth:`sim.env.AlohaEnv.info` plus ``instruction``, ``objects`` (body → pos+quat) and
``episode_seed``. Invalid actions raise :class:`sim.InvalidActionError`; a physics blow-up raises
:class:`sim.PhysicsDivergedError` (and every later step does, until ``reset``).

``reset(seed=s)`` draws the same episode as ``AlohaEnv.reset(seed=s)``; ``reset()`` without a seed draws an episode
seed from ``self.np_random``, so a seeded reset followed by unseeded ones is reproducible.

``import sim`` does not import gymnasium; only this module does.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sim.constants import ACTION_DIM, ARM_JOINTS, ARMS, CAMERAS, CONTROL_HZ, GRIPPER_DIMS, joint_name
from sim.env import AlohaEnv, EnvConfig, Observation
from sim.render import MultiCameraRenderer
from sim.tasks import REGISTRY, make_task

NAMESPACE = "icivla"
VERSION = 0
RENDER_CAMERA = "overhead"  # what render() shows
_DEFAULT_RENDER_SIZE = EnvConfig().camera_sizes[RENDER_CAMERA]
_JOINT_MARGIN = 0.25  # [rad] beyond the joint limits (soft limits can be exceeded a little)
_GRIPPER_POS_BOUND = 2.0  # [m]; the arms reach < 1 m from the robot base frame origin


def env_id(task: str) -> str:
    return f"{NAMESPACE}/{task}-v{VERSION}"


class AlohaGymEnv(gym.Env):
    """A Gymnasium view of :class:`sim.env.AlohaEnv` for one task.

    Args:
        task: a name in ``sim.tasks.REGISTRY``.
        config: scene, camera sizes, whether observations carry images, step limit.
        task_config: overrides of the task's own config (e.g. sampling ranges).
        render_mode: None or "rgb_array" (``render()`` returns the overhead image, (H, W, 3) uint8).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": CONTROL_HZ}

    def __init__(
        self,
        task: str,
        config: EnvConfig | None = None,
        task_config: dict | None = None,
        render_mode: str | None = None,
    ):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.render_mode = render_mode
        self.task_name = task
        self.env = AlohaEnv(make_task(task, task_config), config)
        self.config = self.env.config
        self._images_in_obs = self.config.render and bool(self.config.camera_sizes)
        self._render_renderer: MultiCameraRenderer | None = None
        self._last_obs: Observation | None = None
        self.episode_seed: int | None = None
        self.action_space = self._make_action_space()
        self.observation_space = self._make_observation_space()

    # --- spaces ------------------------------------------------------------------------------------------------
    def _make_action_space(self) -> spaces.Box:
        m = self.env.model
        lo = m.actuator_ctrlrange[:, 0].astype(np.float32).copy()
        hi = m.actuator_ctrlrange[:, 1].astype(np.float32).copy()
        assert lo.shape == (ACTION_DIM,), f"expected {ACTION_DIM} actuators, the model has {lo.shape[0]}"
        for i in GRIPPER_DIMS:  # grippers are commanded as a normalised opening
            lo[i], hi[i] = 0.0, 1.0
        return spaces.Box(lo, hi, shape=(ACTION_DIM,), dtype=np.float32)

    def _make_observation_space(self) -> spaces.Dict:
        m = self.env.model
        lo, hi = [], []
        for arm in ARMS:
            for j in ARM_JOINTS:
                jid = m.joint(joint_name(arm, j)).id
                r = m.jnt_range[jid] if m.jnt_limited[jid] else (-2 * np.pi, 2 * np.pi)
                lo.append(r[0] - _JOINT_MARGIN)
                hi.append(r[1] + _JOINT_MARGIN)
            lo.append(0.0)
            hi.append(1.0)
        self._proprio_lo = np.asarray(lo, dtype=np.float32)
        self._proprio_hi = np.asarray(hi, dtype=np.float32)
        d: dict[str, spaces.Space] = {}
        if self._images_in_obs:
            d["images"] = spaces.Dict(
                {k: spaces.Box(0, 255, shape=(h, w, 3), dtype=np.uint8) for k, (w, h) in self.config.camera_sizes.items()}
            )
        d["proprio"] = spaces.Box(self._proprio_lo, self._proprio_hi, shape=(ACTION_DIM,), dtype=np.float32)
        d["gripper_pos"] = spaces.Box(-_GRIPPER_POS_BOUND, _GRIPPER_POS_BOUND, shape=(2, 3), dtype=np.float32)
        return spaces.Dict(d)

    # --- API ---------------------------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self.episode_seed = int(seed)
        else:
            self.episode_seed = int(self.np_random.integers(0, 2**31 - 1))
        obs = self.env.reset(seed=self.episode_seed)
        self._last_obs = obs
        return self._obs(obs), self._info(self.env.info())

    def step(self, action):
        obs, info = self.env.step(action)
        self._last_obs = obs
        reward = 1.0 if info["success"] else 0.0
        return self._obs(obs), reward, bool(info["terminated"]), bool(info["truncated"]), self._info(info)

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; make the env with render_mode='rgb_array'")
            return None
        if self.env.episode is None:
            raise RuntimeError("call reset() before render()")
        obs = self._last_obs
        if obs is not None and RENDER_CAMERA in obs.images:
            return obs.images[RENDER_CAMERA].copy()
        if self._render_renderer is None:
            size = self.config.camera_sizes.get(RENDER_CAMERA, _DEFAULT_RENDER_SIZE)
            self._render_renderer = MultiCameraRenderer(
                self.env.model, {RENDER_CAMERA: size}, CAMERAS, fast=self.config.scene.render_fast
            )
        return self._render_renderer.render(self.env.data)[RENDER_CAMERA]

    def close(self):
        if self._render_renderer is not None:
            self._render_renderer.close()
            self._render_renderer = None
        self.env.close()
        super().close()

    # --- conversion --------------------------------------------------------------------------------------------
    def _obs(self, obs: Observation) -> dict[str, Any]:
        out: dict[str, Any] = {}
        if self._images_in_obs:
            out["images"] = {k: obs.images[k] for k in self.config.camera_sizes}
        # Clipping is a guard only: the bounds hold the joint limits with a margin.
        out["proprio"] = np.clip(obs.proprio, self._proprio_lo, self._proprio_hi).astype(np.float32)
        out["gripper_pos"] = np.clip(obs.gripper_pos, -_GRIPPER_POS_BOUND, _GRIPPER_POS_BOUND).astype(np.float32)
        return out

    def _info(self, info: dict) -> dict[str, Any]:
        out = dict(info)
        out["instruction"] = self.env.instruction
        out["episode_seed"] = self.episode_seed
        out["objects"] = {k: v.copy() for k, v in (self._last_obs.objects if self._last_obs else {}).items()}
        return out


def register_all() -> list[str]:
    """Register ``icivla/<TaskName>-v0`` for every task in ``sim.tasks.REGISTRY`` (idempotent); returns the ids."""
    ids = []
    for name in REGISTRY:
        eid = env_id(name)
        if eid not in gym.registry:
            gym.register(id=eid, entry_point=f"{__name__}:AlohaGymEnv", kwargs={"task": name})
        ids.append(eid)
    return ids


register_all()

__all__ = ["AlohaGymEnv", "NAMESPACE", "env_id", "register_all"]

"""AlohaEnv: the ALOHA 2 scene with one task, stepped at 50 Hz with 14 joint-target actions.

    env = AlohaEnv(make_task("SingleArmGrasp"))
    obs = env.reset(seed=0)
    obs, info = env.step(action)        # action: (14,) per arm 6 joint targets [rad] + gripper opening 0..1
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from sim.constants import (
    ACTION_DIM,
    ARM_JOINTS,
    ARMS,
    CAMERAS,
    GRIPPER_CTRL_RANGE,
    GRIPPER_DIMS,
    N_SUBSTEPS,
    joint_name,
)
from sim.errors import InvalidActionError, PhysicsDivergedError
from sim.render import MultiCameraRenderer
from sim.scene import SceneConfig, compile_scene
from sim.state import SceneState
from sim.tasks.base import Episode, Progress, Task

_DIVERGENCE_WARNINGS = (
    mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL, mujoco.mjtWarning.mjWARN_BADQACC,
)

NEUTRAL_ARM = np.array([0.0, -0.96, 1.16, 0.0, -0.3, 0.0])
NEUTRAL_GRIPPER = 1.0  # open


@dataclass
class EnvConfig:
    """Args:
    scene: how the MuJoCo scene is built (render-fast settings, gravity compensation, camera framing).
    camera_sizes: camera key → (width, height) [px]. The default overhead view shows a 4 cm cube ≥ 7 px across.
    render: render camera images into observations (off for fast expert evaluation).
    max_steps: episode length in control steps (None: the task's own default).
    """

    scene: SceneConfig = field(default_factory=SceneConfig)
    camera_sizes: dict[str, tuple[int, int]] = field(
        default_factory=lambda: {"overhead": (160, 120), "wrist_left": (96, 72), "wrist_right": (96, 72)}
    )
    render: bool = True
    max_steps: int | None = None

    def __post_init__(self):
        unknown = set(self.camera_sizes) - set(CAMERAS)
        if unknown:
            raise ValueError(f"unknown cameras {sorted(unknown)}; known: {sorted(CAMERAS)}")
        for k, (w, h) in self.camera_sizes.items():
            if not (8 <= w <= 2048 and 8 <= h <= 2048):
                raise ValueError(f"camera {k!r}: size {(w, h)} out of range 8..2048 px")


@dataclass
class Observation:
    images: dict[str, np.ndarray]  # camera key → (H, W, 3) uint8
    proprio: np.ndarray  # (14,) float32
    gripper_pos: np.ndarray  # (2, 3) float32, robot base frame [m], rows left, right
    objects: dict[str, np.ndarray]  # body name → (7,) pos + quat (world), for success checks and the UI


def action_to_ctrl(action: np.ndarray) -> np.ndarray:
    lo, hi = GRIPPER_CTRL_RANGE
    ctrl = np.array(action, dtype=np.float64)
    for i in GRIPPER_DIMS:
        ctrl[i] = lo + np.clip(ctrl[i], 0.0, 1.0) * (hi - lo)
    return ctrl


def validate_action(action) -> np.ndarray:
    try:
        a = np.asarray(action, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise InvalidActionError(f"action must be numeric, got {type(action).__name__}") from e
    if a.shape != (ACTION_DIM,):
        raise InvalidActionError(f"action must have shape ({ACTION_DIM},), got {a.shape}")
    if not np.all(np.isfinite(a)):
        bad = np.flatnonzero(~np.isfinite(a)).tolist()
        raise InvalidActionError(f"action holds NaN or infinite values at indices {bad}")
    return a


class AlohaEnv:
    def __init__(self, task: Task, config: EnvConfig | None = None):
        self.task = task
        self.config = config or EnvConfig()
        self.model = compile_scene(self.config.scene, task.add_objects)
        self.data = mujoco.MjData(self.model)
        self.state = SceneState(self.model, self.data)
        self.max_steps = self.config.max_steps or task.max_steps
        self._renderer: MultiCameraRenderer | None = None
        self._ctrl_lo = self.model.actuator_ctrlrange[:, 0].copy()
        self._ctrl_hi = self.model.actuator_ctrlrange[:, 1].copy()
        # Task objects: every body outside the robot (robot bodies are named "left/..." or "right/...").
        self._object_bodies = [self.model.body(i).name for i in range(1, self.model.nbody) if "/" not in self.model.body(i).name]
        self.episode: Episode | None = None
        self.progress: Progress | None = None
        self.step_count = 0
        self.diverged = False
        self.last_action = np.zeros(ACTION_DIM)

    # --- core API ----------------------------------------------------------------------------------------------
    def reset(self, seed: int | None = None) -> Observation:
        rng = np.random.default_rng(seed)
        mujoco.mj_resetData(self.model, self.data)
        for arm in ARMS:
            for j, q in zip(ARM_JOINTS, NEUTRAL_ARM):
                self.data.qpos[self.model.jnt_qposadr[self.model.joint(joint_name(arm, j)).id]] = q
            for f in ("left_finger", "right_finger"):
                self.data.qpos[self.model.jnt_qposadr[self.model.joint(f"{arm}/{f}").id]] = GRIPPER_CTRL_RANGE[1]
        self.episode = self.task.reset(rng, self.state)
        self.last_action = self.neutral_action()
        self.data.ctrl[:] = action_to_ctrl(self.last_action)
        mujoco.mj_forward(self.model, self.data)
        # Let objects settle on the table with the robot holding its pose.
        for _ in range(20):
            mujoco.mj_step(self.model, self.data)
        self.data.time = 0.0
        self.step_count = 0
        self.diverged = False
        self.progress = Progress(self.episode.subtasks, self.state)
        return self.observe()

    def step(self, action) -> tuple[Observation, dict]:
        if self.episode is None:
            raise RuntimeError("call reset() before step()")
        if self.diverged:
            raise PhysicsDivergedError("the physics diverged in an earlier step; call reset()")
        a = validate_action(action)  # raises before touching the state
        self.last_action = a
        self.data.ctrl[:] = np.clip(action_to_ctrl(a), self._ctrl_lo, self._ctrl_hi)
        warned = [int(self.data.warning[w].number) for w in _DIVERGENCE_WARNINGS]
        for _ in range(N_SUBSTEPS):
            mujoco.mj_step(self.model, self.data)
        # MuJoCo resets the data itself when qpos/qvel/qacc turn NaN, inf or huge (> 1e10), leaving a finite state
        # behind, so its warning counters are what tells a blow-up.
        bad = [w.name for w, n in zip(_DIVERGENCE_WARNINGS, warned) if self.data.warning[w].number > n]
        if bad or not (np.all(np.isfinite(self.data.qpos)) and np.all(np.isfinite(self.data.qvel))):
            self.diverged = True
            what = ", ".join(bad) if bad else "NaN/inf state"
            raise PhysicsDivergedError(
                f"physics diverged at control step {self.step_count} ({what}); MuJoCo reset the state; call reset()"
            )
        self.step_count += 1
        self.progress.update(self.state, self.step_count)
        return self.observe(), self.info()

    def info(self) -> dict:
        p = self.progress
        return {
            "step": self.step_count,
            "subtask_index": p.index,
            "subtask": p.current.name if p.current else None,
            "subtask_instruction": p.current.instruction if p.current else None,
            "completed_at": list(p.completed_at),
            "success": p.success,
            "failure": p.failure,
            "terminated": p.done,
            "truncated": self.step_count >= self.max_steps and not p.done,
        }

    def observe(self) -> Observation:
        images = {}
        if self.config.render:
            if self._renderer is None:
                self._renderer = MultiCameraRenderer(
                    self.model, self.config.camera_sizes, CAMERAS, fast=self.config.scene.render_fast
                )
            images = self._renderer.render(self.data)
        objects = {
            n: np.concatenate([self.state.body_pos(n), self.state.body_quat(n)]).astype(np.float32)
            for n in self._object_bodies
        }
        return Observation(images, self.state.proprio(), self.state.gripper_positions_base(), objects)

    def render(self) -> dict[str, np.ndarray]:
        if self._renderer is None:
            self._renderer = MultiCameraRenderer(
                self.model, self.config.camera_sizes, CAMERAS, fast=self.config.scene.render_fast
            )
        return self._renderer.render(self.data)

    def neutral_action(self) -> np.ndarray:
        return np.concatenate([NEUTRAL_ARM, [NEUTRAL_GRIPPER], NEUTRAL_ARM, [NEUTRAL_GRIPPER]])

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    @property
    def instruction(self) -> str:
        return self.episode.instruction if self.episode else ""

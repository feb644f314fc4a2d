"""MuJoCo ALOHA 2 simulation: scene, tasks with ordered subtasks, closed-loop scripted experts, rendering, IK.

    from sim import list_tasks, make_env
    from sim.experts import make_expert
    env = make_env("SingleArmGrasp")
    obs = env.reset(seed=0)
    expert = make_expert(env)
    obs, info = env.step(expert.act())

``sim`` imports nothing else of ours.
"""

from __future__ import annotations

import os

# Headless rendering by default (EGL on Mesa llvmpipe); a user may choose osmesa or glfw.
os.environ.setdefault("MUJOCO_GL", "egl")

from sim.env import AlohaEnv, EnvConfig, Observation  # noqa: E402
from sim.errors import InvalidActionError, PhysicsDivergedError, SimError, UnknownTaskError  # noqa: E402
from sim.tasks import list_tasks, make_task  # noqa: E402


def make_env(task: str, config: EnvConfig | None = None, task_config: dict | None = None) -> AlohaEnv:
    return AlohaEnv(make_task(task, task_config), config)


__all__ = [
    "AlohaEnv", "EnvConfig", "InvalidActionError", "Observation", "PhysicsDivergedError", "SimError",
    "UnknownTaskError", "list_tasks", "make_env", "make_task",
]

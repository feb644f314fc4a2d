"""MuJoCo ALOHA 2 simulation: scene, tasks with ordered subtasks, closed-loop scripted experts, rendering, IK.

    from sim import list_tasks, make_env
    from sim.experts import make_expert
    env = make_env("SingleArmGrasp")
    obs = env.reset(seed=0)
    expert = make_expert(env)
    obs, info = env.step(expert.act())

``sim`` imports nothing else of ours. The names below load their modules on first use, so ``import sim.constants``
(the robot's layout, pure Python) does not load MuJoCo.
"""

from __future__ import annotations

import importlib
import os

# Headless rendering by default (EGL on Mesa llvmpipe); a user may choose osmesa or glfw. Set before any mujoco import.
os.environ.setdefault("MUJOCO_GL", "egl")

_EXPORTS = {
    "AlohaEnv": "sim.env", "EnvConfig": "sim.env", "Observation": "sim.env",
    "InvalidActionError": "sim.errors", "PhysicsDivergedError": "sim.errors", "SimError": "sim.errors",
    "UnknownTaskError": "sim.errors",
    "list_tasks": "sim.tasks", "list_variants": "sim.tasks", "make_task": "sim.tasks",
}


def make_env(task: str, config=None, task_config: dict | None = None):
    """An ``AlohaEnv`` for the registered ``task`` (``config``: an ``EnvConfig``; ``task_config``: overrides of the
    task's ``default_config()``)."""
    from sim.env import AlohaEnv
    from sim.tasks import make_task

    return AlohaEnv(make_task(task, task_config), config)


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module 'sim' has no attribute {name!r}")
    value = getattr(importlib.import_module(_EXPORTS[name]), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))


__all__ = [
    "AlohaEnv", "EnvConfig", "InvalidActionError", "Observation", "PhysicsDivergedError", "SimError",
    "UnknownTaskError", "list_tasks", "list_variants", "make_env", "make_task",
]

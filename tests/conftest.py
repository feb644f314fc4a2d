"""Fixtures shared by the simulation tests."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before anything imports mujoco (it picks its GL backend on import)

import pytest  # noqa: E402

from sim import EnvConfig, make_env  # noqa: E402


@pytest.fixture(scope="module")
def physics_envs():
    """One render-free env per task, built on first use: ``physics_envs("SortCubes")``."""
    envs: dict[str, object] = {}

    def get(name):
        if name not in envs:
            envs[name] = make_env(name, EnvConfig(render=False))
        return envs[name]

    yield get
    for e in envs.values():
        e.close()

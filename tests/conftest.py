"""Fixtures shared by the simulation tests."""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile

os.environ.setdefault("MUJOCO_GL", "egl")  # before anything imports mujoco (it picks its GL backend on import)
# Whatever a test forgets to point elsewhere lands in a throwaway data dir, never in ./data or the user's library.
os.environ["ICIVLA_DATA_DIR"] = tempfile.mkdtemp(prefix="icivla-test-data-")
atexit.register(shutil.rmtree, os.environ["ICIVLA_DATA_DIR"], True)
# Nor does any test see the checkpoints shipped in checkpoints/: the suite trains its own tiny models.
os.environ["ICIVLA_CHECKPOINTS_DIR"] = tempfile.mkdtemp(prefix="icivla-test-checkpoints-")
atexit.register(shutil.rmtree, os.environ["ICIVLA_CHECKPOINTS_DIR"], True)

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

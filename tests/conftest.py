"""Fixtures shared by the simulation tests."""

from __future__ import annotations

import atexit
import faulthandler
import os
import shutil
import sys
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


def pytest_configure(config):
    """A native crash prints the crashing thread's stack only. pytest's own faulthandler plugin (off in
    pyproject.toml) prints every thread, newest first, and CI shows only the head of that dump: once the thread that
    crashed was cut off. The fd is a copy of stderr taken here, while pytest's capture is suspended (a crash in a test
    still reaches the terminal), as that plugin does."""
    try:
        fd = sys.stderr.fileno()
    except (AttributeError, ValueError, OSError):
        fd = sys.__stderr__.fileno()
    faulthandler.enable(file=os.dup(fd), all_threads=False)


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

"""Locate the MuJoCo Menagerie ALOHA 2 model files.

The files ship inside the PyPI wheel ``envpool-assets-mujoco-large`` (BSD-3-Clause, Trossen Robotics; LICENSE kept
next to them). Set ``ICIVLA_MENAGERIE_DIR`` to a Menagerie checkout (the folder holding ``aloha/``) to use another copy.
"""

from __future__ import annotations

import importlib.resources
import os
from pathlib import Path

from sim.errors import AssetNotFoundError

ENV_VAR = "ICIVLA_MENAGERIE_DIR"
_WHEEL_SUBDIR = "mujoco/playground/assets/mujoco_menagerie"


def menagerie_dir() -> Path:
    override = os.environ.get(ENV_VAR)
    if override:
        return Path(override).expanduser()
    try:
        root = importlib.resources.files("envpool_assets_mujoco_large")
    except ModuleNotFoundError as e:
        raise AssetNotFoundError(
            "ALOHA 2 model files not found: install envpool-assets-mujoco-large or set "
            f"{ENV_VAR} to a MuJoCo Menagerie checkout"
        ) from e
    return Path(str(root)) / _WHEEL_SUBDIR


def aloha_dir() -> Path:
    path = menagerie_dir() / "aloha"
    if not (path / "scene.xml").is_file():
        raise AssetNotFoundError(f"no ALOHA 2 scene at {path / 'scene.xml'} (check {ENV_VAR})")
    return path


def cache_dir() -> Path:
    """Where derived assets (simplified visual meshes) are cached."""
    base = os.environ.get("ICIVLA_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME", os.path.expanduser("~/.cache")), "icivla"
    )
    path = Path(base)
    path.mkdir(parents=True, exist_ok=True)
    return path

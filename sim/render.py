"""Offscreen multi-camera rendering with one mujoco.Renderer per image size."""

from __future__ import annotations

import mujoco
import numpy as np

from sim.scene import FRAME_GROUP


class MultiCameraRenderer:
    """Renders named cameras to uint8 RGB arrays of shape (H, W, 3).

    Args:
        model: the compiled scene.
        sizes: camera key → (width, height) [px].
        cameras: camera key → MuJoCo camera name.
        fast: turn off shadows/reflections and hide the aluminium frame (geom group 1).
    """

    def __init__(self, model: mujoco.MjModel, sizes: dict[str, tuple[int, int]], cameras: dict[str, str], fast=True):
        self._cams = {k: model.camera(cameras[k]).id for k in sizes}
        self._sizes = dict(sizes)
        self._renderers: dict[tuple[int, int], mujoco.Renderer] = {}
        for w, h in set(self._sizes.values()):
            r = mujoco.Renderer(model, height=h, width=w)
            if fast:
                r.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
                r.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
            self._renderers[(w, h)] = r
        self._option = mujoco.MjvOption()
        if fast:
            self._option.geomgroup[FRAME_GROUP] = 0

    def render(self, data: mujoco.MjData) -> dict[str, np.ndarray]:
        out = {}
        for key, cam in self._cams.items():
            r = self._renderers[self._sizes[key]]
            r.update_scene(data, camera=cam, scene_option=self._option)
            out[key] = r.render().copy()
        return out

    def close(self) -> None:
        for r in self._renderers.values():
            r.close()
        self._renderers.clear()

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass

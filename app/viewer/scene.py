"""MjModel → viser scene: one frame per body (posed from data.xpos/xquat), one mesh per visible geom under it."""

from __future__ import annotations

import mujoco
import numpy as np
import viser

from app.viewer.geometry import geom_mesh, geom_rgba, to_rgb255, visible_geoms


class MjSceneView:
    """The visible geoms of one MjModel in a viser scene.

    Args:
        server: the viser server.
        model: read for geometry and static colours only.
        root: scene-tree path under which everything is added.
    """

    def __init__(self, server: viser.ViserServer, model: mujoco.MjModel, root: str = "/mujoco"):
        self.server, self.model, self.root = server, model, root
        self.frames: dict[int, viser.FrameHandle] = {}
        self.meshes: dict[int, viser.MeshHandle] = {}
        self._colors: dict[int, tuple[int, int, int]] = {}
        with server.atomic():
            for gid in visible_geoms(model):
                self._add_geom(gid)

    def _frame(self, bid: int) -> viser.FrameHandle:
        if bid not in self.frames:
            self.frames[bid] = self.server.scene.add_frame(f"{self.root}/body{bid}", show_axes=False)
        return self.frames[bid]

    def _add_geom(self, gid: int) -> None:
        m = self.model
        vf = geom_mesh(m, gid)
        if vf is None:
            return
        bid = int(m.geom_bodyid[gid])
        self._frame(bid)
        rgba = geom_rgba(m, gid)
        color = to_rgb255(rgba)
        self._colors[gid] = color
        self.meshes[gid] = self.server.scene.add_mesh_simple(
            f"{self.root}/body{bid}/geom{gid}", vf[0], vf[1], color=color,
            opacity=float(rgba[3]) if rgba[3] < 1.0 else None, side="double" if m.geom_type[gid] == mujoco.mjtGeom.mjGEOM_PLANE else "front",
            position=m.geom_pos[gid].copy(), wxyz=m.geom_quat[gid].copy(), cast_shadow=False, receive_shadow=False,
        )

    def set_poses(self, xpos: np.ndarray, xquat: np.ndarray) -> None:
        """Move every body frame to data.xpos / data.xquat (world frame, quaternions wxyz)."""
        with self.server.atomic():
            for bid, frame in self.frames.items():
                frame.position = xpos[bid]
                frame.wxyz = xquat[bid]

    def set_colors(self, rgba: np.ndarray) -> None:
        """Apply geom colours drawn at a reset (tasks recolour objects); only changed meshes are sent."""
        for gid, mesh in self.meshes.items():
            color = to_rgb255(geom_rgba(self.model, gid, rgba))
            if color != self._colors[gid]:
                mesh.color = color
                self._colors[gid] = color

    def remove(self) -> None:
        for handle in list(self.meshes.values()) + list(self.frames.values()):
            handle.remove()
        self.meshes.clear()
        self.frames.clear()

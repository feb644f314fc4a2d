"""MjModel geom → triangle mesh (vertices, faces) and display colour, in the geom's own frame."""

from __future__ import annotations

import mujoco
import numpy as np
import trimesh

HIDDEN_GROUPS = (1, 3)  # aluminium frame, collision geoms
PLANE_HALF_DEFAULT = 5.0  # [m] half-size for an infinite plane (size 0)
G = mujoco.mjtGeom
SUPPORTED = {G.mjGEOM_MESH, G.mjGEOM_BOX, G.mjGEOM_PLANE, G.mjGEOM_SPHERE, G.mjGEOM_ELLIPSOID, G.mjGEOM_CAPSULE,
             G.mjGEOM_CYLINDER}


def visible_geoms(model: mujoco.MjModel) -> list[int]:
    """Geoms to draw: not in the frame or collision groups, not fully transparent, of a supported type."""
    return [
        i for i in range(model.ngeom)
        if int(model.geom_group[i]) not in HIDDEN_GROUPS and int(model.geom_type[i]) in SUPPORTED
        and geom_rgba(model, i)[3] > 0.0
    ]


def geom_mesh(model: mujoco.MjModel, i: int) -> tuple[np.ndarray, np.ndarray] | None:
    """(vertices (V, 3) float32, faces (F, 3) uint32) of geom ``i`` in its frame, or None if not drawable."""
    t, size = int(model.geom_type[i]), model.geom_size[i]
    if t == G.mjGEOM_MESH:
        m = int(model.geom_dataid[i])
        va, vn = model.mesh_vertadr[m], model.mesh_vertnum[m]
        fa, fn = model.mesh_faceadr[m], model.mesh_facenum[m]
        return model.mesh_vert[va : va + vn].astype(np.float32), model.mesh_face[fa : fa + fn].astype(np.uint32)
    if t == G.mjGEOM_BOX:
        tm = trimesh.creation.box(extents=2 * size)
    elif t == G.mjGEOM_PLANE:
        hx, hy = (s if s > 0 else PLANE_HALF_DEFAULT for s in size[:2])
        v = np.array([[-hx, -hy, 0], [hx, -hy, 0], [hx, hy, 0], [-hx, hy, 0]], np.float32)
        return v, np.array([[0, 1, 2], [0, 2, 3]], np.uint32)
    elif t == G.mjGEOM_SPHERE:
        tm = trimesh.creation.icosphere(subdivisions=2, radius=size[0])
    elif t == G.mjGEOM_ELLIPSOID:
        tm = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
        tm.vertices *= size
    elif t == G.mjGEOM_CAPSULE:
        tm = trimesh.creation.capsule(height=2 * size[1], radius=size[0], count=[16, 16])
    elif t == G.mjGEOM_CYLINDER:
        tm = trimesh.creation.cylinder(radius=size[0], height=2 * size[1], sections=24)
    else:
        return None
    return np.asarray(tm.vertices, np.float32), np.asarray(tm.faces, np.uint32)


def texture_mean_rgb(model: mujoco.MjModel, tex: int) -> np.ndarray:
    """Mean colour (0..1) of a texture, a stand-in for texturing in the viewer."""
    adr = model.tex_adr[tex]
    n = model.tex_width[tex] * model.tex_height[tex] * model.tex_nchannel[tex]
    px = model.tex_data[adr : adr + n].reshape(-1, model.tex_nchannel[tex])[:, :3]
    return px.mean(axis=0) / 255.0


def geom_rgba(model: mujoco.MjModel, i: int, rgba: np.ndarray | None = None) -> np.ndarray:
    """Display RGBA (0..1): the material's colour (times its texture's mean colour) if it has one, else the geom's.

    Args:
        rgba: the geom colours to use instead of ``model.geom_rgba`` (e.g. as drawn at a reset).
    """
    mat = int(model.geom_matid[i])
    if mat < 0:
        return np.asarray((model.geom_rgba if rgba is None else rgba)[i], float)
    out = np.array(model.mat_rgba[mat], float)
    tex = int(model.mat_texid[mat, mujoco.mjtTextureRole.mjTEXROLE_RGB])
    if tex >= 0:
        out[:3] *= texture_mean_rgb(model, tex)
    return out


def to_rgb255(rgba: np.ndarray) -> tuple[int, int, int]:
    return tuple(int(round(c * 255)) for c in np.clip(rgba[:3], 0.0, 1.0))

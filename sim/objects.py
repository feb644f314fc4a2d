"""Task objects added to the ALOHA 2 scene with MjSpec: free cubes and bars, open bins, a drawer cabinet."""

from __future__ import annotations

import mujoco
import numpy as np

OBJECT_FRICTION = (1.2, 5e-3, 1e-4)
COLORS = {
    "red": (0.85, 0.15, 0.15, 1.0),
    "blue": (0.15, 0.3, 0.9, 1.0),
    "green": (0.15, 0.7, 0.25, 1.0),
    "yellow": (0.9, 0.8, 0.1, 1.0),
    "wood": (0.6, 0.45, 0.3, 1.0),
    "grey": (0.55, 0.55, 0.58, 1.0),
}


def _box(body, name, size, pos=(0, 0, 0), rgba=(0.5, 0.5, 0.5, 1), mass=None, **kw):
    g = body.add_geom()
    g.name = name
    g.type = mujoco.mjtGeom.mjGEOM_BOX
    g.size = np.asarray(size, dtype=float)
    g.pos = np.asarray(pos, dtype=float)
    g.rgba = np.asarray(rgba, dtype=float)
    g.friction = np.asarray(OBJECT_FRICTION)
    g.condim = 4
    g.group = 0
    if mass is not None:
        g.mass = mass
    for k, v in kw.items():
        setattr(g, k, v)
    return g


def add_free_box(spec: mujoco.MjSpec, name: str, half_size, rgba, mass: float = 0.05):
    """A free-floating box body (cube or bar); its freejoint is named ``name``."""
    body = spec.worldbody.add_body()
    body.name = name
    body.pos = np.array([0.0, 0.0, half_size[2]])
    j = body.add_freejoint()
    j.name = name
    _box(body, f"{name}_geom", half_size, rgba=rgba, mass=mass)
    return body


def add_bin(spec: mujoco.MjSpec, name: str, pos, inner_half=(0.055, 0.055), height=0.04, wall=0.006, rgba=None):
    """A static open-top bin standing on the table at ``pos`` (x, y)."""
    rgba = rgba or COLORS["grey"]
    body = spec.worldbody.add_body()
    body.name = name
    body.pos = np.array([pos[0], pos[1], 0.0])
    hx, hy = inner_half
    h = height / 2
    _box(body, f"{name}_floor", (hx + wall, hy + wall, wall / 2), (0, 0, wall / 2), rgba)
    for sx in (-1, 1):
        _box(body, f"{name}_wall_x{sx:+d}", (wall / 2, hy + wall, h), (sx * (hx + wall / 2), 0, h), rgba)
    for sy in (-1, 1):
        _box(body, f"{name}_wall_y{sy:+d}", (hx, wall / 2, h), (0, sy * (hy + wall / 2), h), rgba)
    return body


def add_drawer(spec: mujoco.MjSpec, name: str, pos, travel: float = 0.12):
    """A cabinet with one drawer sliding along world -y (towards the operator) from ``pos`` (x, y).

    The drawer is an open-top tray; its front carries a vertical post ("handle") that a top-down gripper can pinch.
    Joint ``{name}_slide`` is 0 when closed and ``travel`` when fully open.
    """
    wood, grey = COLORS["wood"], COLORS["grey"]
    hx, hy, hz = 0.075, 0.09, 0.035  # tray inner half extents
    wall = 0.006
    cab = spec.worldbody.add_body()
    cab.name = f"{name}_cabinet"
    cab.pos = np.array([pos[0], pos[1], 0.0])
    top_z = 2 * hz + 2 * wall + 0.004
    # Cabinet: two side walls, back wall, top plate. Open at the front (-y) for the tray to slide out.
    for sx in (-1, 1):
        _box(cab, f"{name}_cab_side{sx:+d}", (wall / 2, hy + wall, top_z / 2),
             (sx * (hx + 2 * wall + 0.002), 0, top_z / 2), wood)
    _box(cab, f"{name}_cab_back", (hx + 2.5 * wall, wall / 2, top_z / 2), (0, hy + 1.5 * wall, top_z / 2), wood)
    _box(cab, f"{name}_cab_top", (hx + 2.5 * wall + 0.002, hy + 2 * wall, wall / 2), (0, 0, top_z + wall / 2), wood)

    tray = cab.add_body()
    tray.name = name
    tray.pos = np.array([0.0, 0.0, 0.0])
    j = tray.add_joint()
    j.name = f"{name}_slide"
    j.type = mujoco.mjtJoint.mjJNT_SLIDE
    j.axis = np.array([0.0, -1.0, 0.0])
    j.range = np.array([0.0, travel])
    j.damping = np.array([3.0, 0.0, 0.0])  # linear damping (mujoco 4: polynomial coefficients)
    j.frictionloss = 0.3
    j.armature = 0.01
    _box(tray, f"{name}_floor", (hx + wall, hy + wall, wall / 2), (0, 0, wall / 2 + 0.001), grey, mass=0.2)
    for sx in (-1, 1):
        _box(tray, f"{name}_wall_x{sx:+d}", (wall / 2, hy + wall, hz), (sx * (hx + wall / 2), 0, hz + wall), grey, mass=0.05)
    _box(tray, f"{name}_back", (hx, wall / 2, hz), (0, hy + wall / 2, hz + wall), grey, mass=0.05)
    _box(tray, f"{name}_front", (hx + wall, wall / 2, hz + 0.004), (0, -hy - wall / 2, hz + wall + 0.004), wood, mass=0.05)
    # Handle: a post standing in front of the drawer front, tall enough to pinch from above.
    _box(tray, f"{name}_handle", (0.012, 0.01, 0.03), (0, -hy - wall - 0.022, 0.06), COLORS["yellow"], mass=0.02)
    _box(tray, f"{name}_handle_arm", (0.008, 0.014, 0.006), (0, -hy - wall - 0.008, 0.075), COLORS["yellow"], mass=0.01)
    return tray

"""Success predicates shared by tasks (pure functions of the scene state)."""

from __future__ import annotations

import numpy as np

from sim.constants import ARMS
from sim.state import SceneState


def above(s: SceneState, arm: str, body: str, lo=0.04, hi=0.16, radius=0.025) -> bool:
    """The open gripper hovers over ``body``: within ``radius`` horizontally, ``lo``..``hi`` above it [m]."""
    g, b = s.gripper_pos(arm), s.body_pos(body)
    return bool(np.linalg.norm(g[:2] - b[:2]) < radius and lo < g[2] - b[2] < hi and s.gripper_opening(arm) > 0.5)


def in_box(s: SceneState, body: str, center, half_xy, z_max: float) -> bool:
    """Body origin inside an axis-aligned region and below ``z_max``."""
    p = s.body_pos(body)
    return bool(abs(p[0] - center[0]) < half_xy[0] and abs(p[1] - center[1]) < half_xy[1] and p[2] < z_max)


def released(s: SceneState, body: str) -> bool:
    """No finger of either gripper touches ``body``."""
    return not any(any(s.touching(a, body).values()) for a in ARMS)


def lifted(s: SceneState, arm: str, body: str, z: float) -> bool:
    return s.grasped(arm, body) and s.body_pos(body)[2] > z

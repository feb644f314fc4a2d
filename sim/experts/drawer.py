"""Expert for DrawerPlace: pinch the handle and pull, place the cube in the tray, pinch the handle and push."""

from __future__ import annotations

import numpy as np

from sim.experts.base import Skill
from sim.experts.skills import carry_phase, park_goal, pick_phases, place_phases, release_phases, with_goals
from sim.tasks.drawer import DRAWER_TRAVEL, HANDLE_OFFSET, drop_point, handle_point, slide

# The handle is pinched across world x with the gripper housing facing the operator (-y), away from the cabinet.
HANDLE_YAW = -np.pi / 2


def move_drawer_phases(arm: str, opening: float):
    """Pinch the handle and slide the drawer until it is open ``opening`` [m] (within 3 mm), let go, back off.

    The hand aims 1 cm past the target so the drawer always gets there (the slide's end stops it); the drawer's
    measured opening, not the hand's position, ends the move.
    """
    pick = pick_phases(arm, "drawer", grasp_point=handle_point, period=2 * np.pi, yaw_offset=HANDLE_YAW, hover=0.06)
    closing = opening < DRAWER_TRAVEL / 2
    aim = opening + (-0.01 if closing else 0.01)

    def goal(s):
        return s.body_pos("drawer_cabinet") + HANDLE_OFFSET + np.array([0.0, -aim, 0.0])

    move = carry_phase(arm, "drawer", goal, name="push" if closing else "pull", yaw=lambda s: HANDLE_YAW,
                       tol=0.05, speed=0.12)
    move.until = (lambda s: slide(s) <= opening + 0.003) if closing else (lambda s: slide(s) >= opening - 0.003)
    return [*pick, move, *release_phases(arm, up=0.07)]


def drawer_skills(drawer_arm: str, cube_arm: str, cube: str = "cube") -> list[Skill]:
    return [
        Skill(move_drawer_phases(drawer_arm, DRAWER_TRAVEL - 0.005)),
        Skill(with_goals(place_phases(cube_arm, cube, drop_point, carry_height=0.15, release_height=0.045),
                         park_goal(drawer_arm))),
        Skill(with_goals(move_drawer_phases(drawer_arm, 0.0), park_goal(cube_arm))),
    ]


def skills(episode) -> list[Skill]:
    p = episode.params
    return drawer_skills(p["drawer_arm"], p["cube_arm"], p["cube"])

"""Expert for DrawerPlace: pinch the handle and pull, place the cube in the tray, pinch the handle and push."""

from __future__ import annotations

import numpy as np

from sim.experts.base import Skill
from sim.experts.skills import carry_phase, park_goal, pick_phases, place_phases, release_phases, with_goals
from sim.tasks.drawer import CLOSED_AT, DRAWER_TRAVEL, drop_point, handle_point

# The handle is pinched across world x with the gripper housing facing the operator (-y), away from the cabinet.
HANDLE_YAW = -np.pi / 2


def move_drawer_phases(arm: str, to: float):
    """Pinch the handle and slide the drawer to opening ``to`` [m], then let go and back off."""
    pick = pick_phases(arm, "drawer", grasp_point=handle_point, period=2 * np.pi, yaw_offset=HANDLE_YAW, hover=0.06)

    def goal(s):
        cab = s.body_pos("drawer_cabinet")
        return np.array([cab[0], cab[1] - to, 0.0]) + np.array([0.0, -0.118, 0.065])

    move = carry_phase(arm, "drawer", goal, name="pull" if to > 0 else "push", yaw=lambda s: HANDLE_YAW,
                       tol=0.006, speed=0.12)
    return [*pick, move, *release_phases(arm, up=0.07)]


def drawer_skills(drawer_arm: str, cube_arm: str, cube: str = "cube") -> list[Skill]:
    return [
        Skill(move_drawer_phases(drawer_arm, DRAWER_TRAVEL - 0.005)),
        Skill(with_goals(place_phases(cube_arm, cube, drop_point, carry_height=0.15, release_height=0.045),
                         park_goal(drawer_arm))),
        Skill(with_goals(move_drawer_phases(drawer_arm, CLOSED_AT / 3), park_goal(cube_arm))),
    ]


def skills(episode) -> list[Skill]:
    p = episode.params
    return drawer_skills(p["drawer_arm"], p["cube_arm"], p["cube"])

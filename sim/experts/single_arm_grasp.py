"""Expert for SingleArmGrasp: approach above the cube, descend and close, lift. A grasp that closes off centre (or
slips while lifting) starts over from the approach, in the grasp subtask as in the lift."""

from __future__ import annotations

from sim.experts.base import ArmGoal, Phase, Skill
from sim.experts.skills import HOVER, carry_phase, pick_phases


LIFT_GOAL_Z = 0.16  # the lift is carried 6 cm past the 10 cm that counts as lifted


def skills(episode) -> list[Skill]:
    """Also LiftCubeHigh's (``sim/tasks/variants.py``), whose episode names its own ``lift_goal_z``."""
    arm, cube = episode.params["arm"], episode.params["cube"]
    z = episode.params.get("lift_goal_z", LIFT_GOAL_Z)
    pick = pick_phases(arm, cube, regrasp=True)
    lift = carry_phase(arm, cube, lambda s: s.body_pos(cube) * [1, 1, 0] + [0, 0, z], name="lift")
    return [Skill(pick[:1]), Skill(pick), Skill(pick + [lift])]

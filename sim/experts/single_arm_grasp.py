"""Expert for SingleArmGrasp: approach above the cube, descend and close, lift. A grasp that closes off centre (or
slips while lifting) starts over from the approach, in the grasp subtask as in the lift."""

from __future__ import annotations

from sim.experts.base import ArmGoal, Phase, Skill
from sim.experts.skills import HOVER, carry_phase, pick_phases


def skills(episode) -> list[Skill]:
    arm, cube = episode.params["arm"], episode.params["cube"]
    pick = pick_phases(arm, cube, regrasp=True)
    lift = carry_phase(arm, cube, lambda s: s.body_pos(cube) * [1, 1, 0] + [0, 0, 0.16], name="lift")
    return [Skill(pick[:1]), Skill(pick), Skill(pick + [lift])]

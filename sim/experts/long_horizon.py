"""Experts for the long-horizon tasks: the component tasks' skills in sequence."""

from __future__ import annotations

from sim.experts.base import Skill
from sim.experts.drawer import drawer_skills
from sim.experts.dual_arm_lift import lift_skills
from sim.experts.skills import park_goal, place_phases, with_goals


def drawer_then_sort(episode) -> list[Skill]:
    d, c = episode.params["drawer_arm"], episode.params["cube_arm"]
    place_blue = with_goals(place_phases(d, "blue_cube", lambda s: s.body_pos("blue_bin")), park_goal(c))
    return drawer_skills(d, c, cube="red_cube") + [Skill(place_blue)]


def sort_then_lift(episode) -> list[Skill]:
    arm = episode.params["arm"]
    return [Skill(place_phases(arm, "red_cube", lambda s: s.body_pos("red_bin")))] + lift_skills()

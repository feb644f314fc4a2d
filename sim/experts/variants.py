"""Experts for the adaptation variants (``sim/tasks/variants.py``): the known skills, re-bound to the variant."""

from __future__ import annotations

from sim.experts.base import Skill
from sim.experts.drawer import drawer_skills
from sim.experts.skills import carry_phase, park_goal, pick_phases, place_phases, with_goals


def sort_cubes_swapped(episode) -> list[Skill]:
    """One pick-and-place per cube, into the bin of the other colour, with the arm on that cube's side."""
    p = episode.params
    return [Skill(place_phases(p["arms"][col], f"{col}_cube", lambda s, b=p["targets"][col]: s.body_pos(b)))
            for col in p["order"]]


def sort_then_drawer(episode) -> list[Skill]:
    """The blue cube into its bin by the drawer arm (the cube arm parked), then DrawerThenSort's drawer skills."""
    d, c = episode.params["drawer_arm"], episode.params["cube_arm"]
    place_blue = with_goals(place_phases(d, "blue_cube", lambda s: s.body_pos("blue_bin")), park_goal(c))
    return [Skill(place_blue)] + drawer_skills(d, c, cube="red_cube")


def lift_cube_high(episode) -> list[Skill]:
    """SingleArmGrasp's skills (re-grasping picks) with the lift carried 6 cm past the variant's height, as
    SingleArmGrasp's lift is carried 6 cm past its own."""
    arm, cube, z = episode.params["arm"], episode.params["cube"], episode.params["lift_z"]
    pick = pick_phases(arm, cube, regrasp=True)
    lift = carry_phase(arm, cube, lambda s: s.body_pos(cube) * [1, 1, 0] + [0, 0, z + 0.06], name="lift")
    return [Skill(pick[:1]), Skill(pick), Skill(pick + [lift])]

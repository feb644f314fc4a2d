"""Experts for the adaptation variants (``sim/tasks/variants.py``): the known skills, re-bound to the variant."""

from __future__ import annotations

from sim.experts.base import Skill
from sim.experts.drawer import drawer_skills
from sim.experts.skills import park_goal, place_phases, with_goals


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


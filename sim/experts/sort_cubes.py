"""Expert for SortCubes: one pick-and-place per cube, with the arm on that bin's side."""

from __future__ import annotations

from sim.experts.base import Skill
from sim.experts.skills import place_phases


def skills(episode) -> list[Skill]:
    out = []
    for col in episode.params["order"]:
        arm = episode.params["arms"][col]
        out.append(Skill(place_phases(arm, f"{col}_cube", lambda s, b=f"{col}_bin": s.body_pos(b))))
    return out

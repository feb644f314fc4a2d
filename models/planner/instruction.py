"""The instruction planner: a free-text global instruction → an ordered list of subtask instructions.

    plan = plan_instruction("put the blue cube in the left bin")
    plan.task, plan.subtasks     # "SortCubes", ["put the blue cube in the blue bin with the left gripper", ...]
    plan = plan_instruction("stack the red cube on the blue one", library_sources(store))
    plan.source, plan.matched    # "library-episode", the id of the nearest teleoperated episode
    plan_instruction("make me a sandwich")   # UnknownInstructionError, with a message for the user

1. Words (``words.py``) say which known task families an instruction can mean (the objects it names: a drawer, a
   bin, a bar, a block handed over ...) and fill the family's slots (colours, order, which arm); MiniLM's cosine to
   the family's own templates (``families.py``) picks among the allowed families and is the plan's ``score``.
2. A library episode (``EpisodePlanSource``: what the library keeps of an episode — its instruction and its ordered
   subtask instructions) is the plan when its instruction is nearer (cosine) than every family template and it
   names every colour and side the instruction names. This covers a task first seen through teleoperated demos,
   and a variant of a known one (e.g. a swapped colour→bin mapping) recorded with its own instruction. With
   ``hints`` (the scene's layout: which arm is on which object's side), an episode laid out like the scene is
   preferred among equally near ones, and one laid out the other way round is mirrored (``layout.py``; the plan
   says ``mirrored``).
3. Neither above ``min_score``: ``UnknownInstructionError``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping

import numpy as np

from models.planner.families import FAMILIES, Family
from models.planner.layout import arms_agreement, fit_to_layout
from models.planner.text_match import normalise, similarities
from models.planner.words import COLORS, SIDES, Words, read_words

FAMILY, LIBRARY = "task-family", "library-episode"
MIN_SCORE = 0.4  # "make me a sandwich" scores <= 0.2 against every template; paraphrases of a family 0.6-0.9


class UnknownInstructionError(ValueError):
    """The instruction maps to no known task family and no library episode; ``str(e)`` is for the user."""


@dataclass(frozen=True)
class EpisodePlanSource:
    """What a library episode offers the planner.

    Args:
        episode_id: the library's episode id.
        task: its task name (a sim task, or a new one first seen through teleoperated demos).
        instruction: its global instruction.
        subtasks: its ordered subtask instructions (the segmenter's spans, in order).
    """

    episode_id: str
    task: str
    instruction: str
    subtasks: tuple[str, ...]

    def __post_init__(self):
        object.__setattr__(self, "subtasks", tuple(str(s) for s in self.subtasks))
        if not self.subtasks:
            raise ValueError(f"library episode {self.episode_id!r} has no subtasks to plan with")


@dataclass(frozen=True)
class Plan:
    """Args:
    task: the sim task name when a known family matched, else None.
    instruction: the user's text.
    subtasks: the ordered subtask instructions (the strings the sim task / library episode uses).
    source: "task-family" or "library-episode".
    score: MiniLM cosine of the instruction to what it matched.
    matched: the family template or the library episode id it matched.
    slots: the family's slot values (colour, order, arms); empty for a library episode.
    unresolved: slots neither the words nor the hints gave (filled with a default; e.g. which arm picks a cube
        when the instruction does not say and no scene hint was passed).
    library_task: the matched library episode's task name (library plans only).
    mirrored: the library episode's arms were exchanged to fit the scene's layout (library plans only).
    """

    task: str | None
    instruction: str
    subtasks: list[str]
    source: str
    score: float
    matched: str
    slots: dict[str, str] = field(default_factory=dict)
    unresolved: tuple[str, ...] = ()
    library_task: str | None = None
    mirrored: bool = False

    def to_dict(self) -> dict:
        return {"task": self.task, "instruction": self.instruction, "subtasks": list(self.subtasks),
                "source": self.source, "score": self.score, "matched": self.matched, "slots": dict(self.slots),
                "unresolved": list(self.unresolved), "library_task": self.library_task,
                "mirrored": self.mirrored}


def _family_candidates(w: Words) -> tuple[list[Family], list[str]]:
    """The families the words allow, and why the others were not (for the error message)."""
    if w.unsupported:
        return [], [f"none of the known tasks can {w.unsupported[0]!r}"]
    allowed, why = [], []
    for fam in FAMILIES.values():
        if not fam.gate(w):
            continue
        foreign = [c for c in w.colors if fam.colors and c not in fam.colors]
        if foreign:
            why.append(f"{fam.task} has no {foreign[0]} object (it has {', '.join(fam.colors)})")
            continue
        if fam.own_color_bins and _mixed_bin_clause(w):
            why.append(f"{fam.task} puts each cube into the bin of its own colour")
            continue
        allowed.append(fam)
    return allowed, why


def _mixed_bin_clause(w: Words) -> bool:
    """A clause names a bin and two different colours ("put the red cube in the blue bin")."""
    return any(w.clause_has(ci, "bin") and len(set(w.clause_colors(ci))) > 1 for ci in range(len(w.clauses)))


def _best_family(text: str, w: Words):
    fams, why = _family_candidates(w)
    best = None
    for fam in fams:
        sims = similarities(text, list(fam.templates))
        i = int(np.argmax(sims))
        if best is None or sims[i] > best[1]:
            best = (fam, float(sims[i]), fam.templates[i])
    return best, why


def _consistent(w: Words, ep: EpisodePlanSource) -> bool:
    """Every colour and side the instruction names appears in the episode's own texts."""
    said = {t for t in w.tokens if t in COLORS or t in SIDES}
    theirs = set(read_words(" , ".join((ep.instruction, *ep.subtasks))).tokens)
    return said <= theirs


TIE = 1e-4  # cosines this close count as equally near (the same instruction text)


def _best_episode(text: str, w: Words, episodes: list[EpisodePlanSource], hints: Mapping[str, str]):
    eps = [e for e in episodes if _consistent(w, e)]
    if not eps:
        return None
    sims = similarities(text, [e.instruction for e in eps])
    top = float(np.max(sims))

    def key(i):
        agree, disagree = arms_agreement(eps[i].subtasks, hints)
        return sims[i] >= top - TIE, bool(agree and not disagree), float(sims[i]), -i

    i = max(range(len(eps)), key=key)
    return eps[i], float(sims[i])


def plan_instruction(text: str, library_episodes: list[EpisodePlanSource] | None = None, *,
                     min_score: float = MIN_SCORE, hints: Mapping[str, str] | None = None) -> Plan:
    """The plan for ``text`` (see the module docstring). ``hints``: slot values the scene fixes where the words are
    silent (``families.slot_hints``); the words win where they speak."""
    if not isinstance(text, str) or not text.strip():
        raise UnknownInstructionError("the instruction is empty: say what the robot should do, e.g. "
                                      "'pick up the red cube'")
    if not 0.0 <= min_score <= 1.0:
        raise ValueError(f"min_score must be in [0, 1], got {min_score}")
    text = text.strip()
    w = read_words(text)
    fam, why = _best_family(normalise(text), w)
    ep = _best_episode(normalise(text), w, list(library_episodes or []), dict(hints or {}))
    fam_ok = fam is not None and fam[1] >= min_score
    ep_ok = ep is not None and ep[1] >= min_score
    if ep_ok and (not fam_ok or ep[1] > fam[1]):
        e, score = ep
        subtasks, mirrored = fit_to_layout(e.subtasks, dict(hints or {}))
        return Plan(None, text, subtasks, LIBRARY, score, e.episode_id, library_task=e.task, mirrored=mirrored)
    if fam_ok:
        family, score, template = fam
        slots, unresolved = family.resolve(w, dict(hints or {}))
        return Plan(family.task, text, family.subtasks(slots), FAMILY, score, template, slots, tuple(unresolved))
    raise UnknownInstructionError(_unknown_message(text, fam, ep, why, min_score, library_episodes))


def _unknown_message(text, fam, ep, why, min_score, library_episodes) -> str:
    known = ", ".join(FAMILIES)
    parts = [f"I don't know how to do {text!r}: it matches none of the known tasks ({known})"]
    parts.append(f"and no episode of the library ({len(library_episodes or [])} searched)")
    near = [f"{fam[0].task} {fam[1]:.2f}"] if fam else []
    near += [f"library episode {ep[0].episode_id} {ep[1]:.2f}"] if ep else []
    msg = " ".join(parts) + "."
    if why:
        msg += " " + "; ".join(why) + "."
    if near:
        msg += f" Nearest: {', '.join(near)} (below {min_score:.2f})."
    return msg + (" Try e.g. 'pick up the red cube' or 'open the drawer, put the blue cube inside and close it',"
                  " or record demonstrations of the new task in the Teleoperate panel.")


__all__ = ["EpisodePlanSource", "FAMILY", "LIBRARY", "MIN_SCORE", "Plan", "UnknownInstructionError",
           "plan_instruction"]

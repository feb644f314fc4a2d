"""A library plan fitted to the scene's layout: which arm handles which object.

A library episode's subtask instructions name the arm that did each step ("put the red cube in the blue bin with the
left gripper"), which is the arm on that object's side of the table *in that episode*. A scene laid out the other way
round (the red cube on the right) needs the mirrored plan. The scene's layout comes as the planner's ``hints``
(``families.slot_hints``: "<object>_arm" → side, e.g. ``{"red_arm": "right", "drawer_arm": "left"}``, what the
overhead camera shows), never from the simulator's progress.

    arms_agreement(subtasks, hints)       # (agreeing, disagreeing) steps
    fit_to_layout(subtasks, hints)        # (subtasks, True) mirrored when every named step disagrees
"""

from __future__ import annotations

import re

from models.planner.words import ARM_NOUNS, COLORS, OBJECT_WORDS, SIDES, other

_WORD = re.compile(r"[a-z]+")


def step_arm(text: str) -> tuple[str | None, str | None]:
    """(the object a subtask instruction acts on, the side of the arm it names): the first colour word, else the
    first object noun ("drawer", "bar", …); the side is a "left"/"right" followed by an arm noun."""
    toks = _WORD.findall(text.lower())
    obj = next((t for t in toks if t in COLORS), None) or next((OBJECT_WORDS[t] for t in toks if t in OBJECT_WORDS),
                                                               None)
    side = next((t for t, n in zip(toks, toks[1:]) if t in SIDES and n in ARM_NOUNS), None)
    return obj, side


def arms_agreement(subtasks, hints) -> tuple[int, int]:
    """How many of ``subtasks`` name the arm the scene's ``hints`` give for their object, and how many the other."""
    agree = disagree = 0
    for s in subtasks:
        obj, side = step_arm(s)
        want = hints.get(f"{obj}_arm") if obj else None
        if want in SIDES and side is not None:
            agree += want == side
            disagree += want != side
    return agree, disagree


def mirror(text: str) -> str:
    """``text`` with "left" and "right" exchanged."""
    return re.sub(r"\b(left|right)\b", lambda m: other(m.group(1)), text)


def fit_to_layout(subtasks, hints) -> tuple[list[str], bool]:
    """``subtasks`` as they are when they agree with ``hints`` (or say nothing about arms), mirrored (True) when
    every step that names an arm for an object the hints place names the other one."""
    subtasks = list(subtasks)
    agree, disagree = arms_agreement(subtasks, hints or {})
    if disagree and not agree:
        return [mirror(s) for s in subtasks], True
    return subtasks, False


__all__ = ["arms_agreement", "fit_to_layout", "mirror", "step_arm"]

"""The known task families: for each sim task (``sim/tasks``), its instruction templates, which words it needs, its
slots (colour, order, which arm does what) and the ordered subtask instructions a choice of slots gives — exactly
the strings the sim task writes for that scene, so retrieval by subtask instruction finds the library's windows.

    fam = FAMILIES["SortCubes"]
    slots, unresolved = fam.resolve(read_words("put the blue cube in the left bin"), hints={})
    fam.subtasks(slots)   # ["put the blue cube in the blue bin with the left gripper",
                          #  "put the red cube in the red bin with the right gripper"]

Which arm does a step is a property of the scene (the arm on the object's side of the table), which a global
instruction often leaves out ("pick up the red cube"). The words win when they say it; otherwise ``hints`` (what the
caller knows of the scene's layout, e.g. ``slot_hints(task, episode.params)``: which side the objects lie on, as the
overhead camera shows) fill it; otherwise a default, listed in ``unresolved``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Mapping

from models.planner.words import Words, other
from sim.tasks.drawer import INSTRUCTIONS as DRAWER_INSTRUCTIONS, drawer_subtasks
from sim.tasks.dual_arm_lift import INSTRUCTIONS as LIFT_INSTRUCTIONS, DualArmLift
from sim.tasks.handover import INSTRUCTIONS as HANDOVER_INSTRUCTIONS, handover_subtasks
from sim.tasks.long_horizon import DrawerThenSort, SortThenLift
from sim.tasks.single_arm_grasp import COLOR_CHOICES as GRASP_COLORS, INSTRUCTIONS as GRASP_INSTRUCTIONS
from sim.tasks.sort_cubes import COLORS_USED as SORT_COLORS, INSTRUCTIONS as SORT_INSTRUCTIONS

HANDOVER_COLORS = ("yellow", "red", "blue")
DRAWER_COLORS = ("red", "blue", "green")
DEFAULT_ARM = "right"

Slots = dict[str, str]


@dataclass(frozen=True)
class Family:
    """Args:
    task: the sim task name.
    templates: every global instruction the sim task writes (templates filled with each slot value).
    gate: the words an instruction must (and must not) hold to mean this family.
    resolve: (words, hints) → (slots, names of the slots filled by default).
    subtasks: slots → the ordered subtask instructions.
    colors: the colours this family's objects come in (a colour outside them is another task).
    own_color_bins: each cube goes into the bin of its own colour (a clause naming a bin and two colours — "the
        red cube in the blue bin" — asks for something else).
    """

    task: str
    templates: tuple[str, ...]
    gate: Callable[[Words], bool]
    resolve: Callable[[Words, Mapping[str, str]], tuple[Slots, list[str]]]
    subtasks: Callable[[Slots], list[str]]
    colors: tuple[str, ...] = ()
    own_color_bins: bool = False


def _pick(name: str, said: str | None, hints: Mapping[str, str], default: str, unresolved: list[str]) -> str:
    if said:
        return said
    if hints.get(name):
        return str(hints[name])
    unresolved.append(name)
    return default


def _first(xs):
    return xs[0] if xs else None


def _arm_in_clause_with(w: Words, evidence: str, without: str | None = None) -> str | None:
    """The side of an arm mentioned in a clause that names ``evidence`` (and not ``without``)."""
    for m in w.arm_mentions:
        if w.clause_has(m.clause, evidence) and not (without and w.clause_has(m.clause, without)):
            return m.side
    return None


def _only_arm(w: Words) -> str | None:
    sides = {m.side for m in w.arm_mentions}
    return sides.pop() if len(sides) == 1 else None


# ---------------------------------------------------------------------------------------------- SingleArmGrasp
def _grasp_resolve(w, hints):
    un: list[str] = []
    color = _pick("color", _first([c for c in w.colors if c in GRASP_COLORS]), hints, GRASP_COLORS[0], un)
    arm = _pick("arm", _only_arm(w), hints, DEFAULT_ARM, un)
    return {"color": color, "arm": arm}, un


def _grasp_subtasks(s):
    return [f"move the {s['arm']} gripper above the {s['color']} cube",
            f"grasp the {s['color']} cube with the {s['arm']} gripper",
            f"lift the {s['color']} cube"]


# ---------------------------------------------------------------------------------------------- SortCubes
def _bin_side_of(w: Words, color: str) -> str | None:
    """"the blue cube ... the left bin" (one clause) or "the left bin" when only one is named: the side of
    ``color``'s bin, hence of its arm."""
    for side, ci in w.bin_sides:
        if color in w.clause_colors(ci):
            return side
    return None


def _sort_resolve(w, hints):
    un: list[str] = []
    said = [c for c in w.colors if c in SORT_COLORS]
    first = _pick("first", _first(said), hints, SORT_COLORS[0], un)
    second = other_color(first)
    arms: dict[str, str | None] = {}
    for c in SORT_COLORS:
        arm = next((m.side for m in w.arm_mentions if c in w.clause_colors(m.clause)), None)
        arms[c] = arm or _bin_side_of(w, c)
    if arms[first] is None and arms[second] is None and len(said) <= 1 and w.bin_sides:
        arms[first] = w.bin_sides[0][0]  # "put it in the left bin"
    if arms[first] is None and arms[second] is None and len(said) <= 1:
        arms[first] = _only_arm(w)
    if arms[first] is None and arms[second] is not None:
        arms[first] = other(arms[second])
    first_arm = _pick(f"{first}_arm", arms[first], hints, DEFAULT_ARM, un)
    return {"first": first, "second": second, f"{first}_arm": first_arm, f"{second}_arm": other(first_arm)}, un


def other_color(c: str) -> str:
    return SORT_COLORS[1] if c == SORT_COLORS[0] else SORT_COLORS[0]


def _sort_subtasks(s):
    return [f"put the {c} cube in the {c} bin with the {s[f'{c}_arm']} gripper" for c in (s["first"], s["second"])]


# ---------------------------------------------------------------------------------------------- Handover
def _handover_resolve(w, hints):
    un: list[str] = []
    color = _pick("color", _first([c for c in w.colors if c in HANDOVER_COLORS]), hints, HANDOVER_COLORS[0], un)
    src = _first([m.side for m in w.arm_mentions if m.role == "from"])
    dst = _first([m.side for m in w.arm_mentions if m.role == "to"])
    if src is None and dst is not None:
        src = other(dst)
    src = _pick("src", src, hints, DEFAULT_ARM, un)
    return {"color": color, "src": src, "dst": other(src)}, un


def _handover_subtasks(s):
    return [t.instruction for t in handover_subtasks(s["src"], s["dst"], s["color"])]


# ---------------------------------------------------------------------------------------------- drawers
def _drawer_arms(w: Words, hints, un, bin_is_drawer_side: bool = False) -> dict[str, str]:
    drawer_arm = _arm_in_clause_with(w, "drawer", without="cube")
    cube_arm = _arm_in_clause_with(w, "cube", without="bin" if bin_is_drawer_side else None)
    if cube_arm is None and drawer_arm is None and bin_is_drawer_side:
        drawer_arm = _arm_in_clause_with(w, "bin") or _first([s for s, _ in w.bin_sides])
    if cube_arm is None and drawer_arm is not None:
        cube_arm = other(drawer_arm)
    cube_arm = _pick("cube_arm", cube_arm, hints, DEFAULT_ARM, un)
    return {"cube_arm": cube_arm, "drawer_arm": other(cube_arm)}


def _drawer_resolve(w, hints):
    un: list[str] = []
    color = _pick("color", _first([c for c in w.colors if c in DRAWER_COLORS]), hints, DRAWER_COLORS[0], un)
    return {"color": color, **_drawer_arms(w, hints, un)}, un


def _drawer_subtasks(s):
    return [t.instruction for t in drawer_subtasks(s["drawer_arm"], s["cube_arm"], s["color"])]


def _drawer_sort_resolve(w, hints):
    un: list[str] = []
    return _drawer_arms(w, hints, un, bin_is_drawer_side=True), un


def _drawer_sort_subtasks(s):
    return [t.instruction for t in drawer_subtasks(s["drawer_arm"], s["cube_arm"], "red", cube="red_cube")] + [
        f"put the blue cube in the blue bin with the {s['drawer_arm']} gripper"]


# ---------------------------------------------------------------------------------------------- lifts
def _lift_subtasks(_s):
    return [t.instruction for t in DualArmLift.subtasks()]


def _sort_lift_resolve(w, hints):
    un: list[str] = []
    arm = (_arm_in_clause_with(w, "cube") or _arm_in_clause_with(w, "bin") or _first([s for s, _ in w.bin_sides]))
    return {"arm": _pick("arm", arm, hints, DEFAULT_ARM, un)}, un


def _sort_lift_subtasks(s):
    return [f"put the red cube in the red bin with the {s['arm']} gripper", *_lift_subtasks(s)]


# ---------------------------------------------------------------------------------------------- gates
def _has(w: Words, *names: str) -> bool:
    return any(n in w.evidence for n in names)


FAMILIES: dict[str, Family] = {f.task: f for f in (
    Family("SingleArmGrasp", tuple(t.format(color=c) for t in GRASP_INSTRUCTIONS for c in GRASP_COLORS),
           lambda w: _has(w, "cube", "block") and not _has(w, "handover", "drawer", "bin", "bar", "sort"),
           _grasp_resolve, _grasp_subtasks, GRASP_COLORS),
    Family("SortCubes", tuple(t.format(a=a, b=other_color(a)) for t in SORT_INSTRUCTIONS for a in SORT_COLORS),
           lambda w: _has(w, "bin", "sort") and not _has(w, "drawer", "bar", "handover"),
           _sort_resolve, _sort_subtasks, SORT_COLORS, own_color_bins=True),
    Family("DualArmLift", LIFT_INSTRUCTIONS,
           lambda w: _has(w, "bar", "both") and not _has(w, "cube", "block", "bin", "drawer", "handover", "sort"),
           lambda w, h: ({}, []), _lift_subtasks),
    Family("Handover", tuple(t.format(color=c, src=s, dst=other(s)) for t in HANDOVER_INSTRUCTIONS
                             for c in HANDOVER_COLORS for s in ("left", "right")),
           lambda w: _has(w, "handover") and not _has(w, "drawer", "bin", "bar"),
           _handover_resolve, _handover_subtasks, HANDOVER_COLORS),
    Family("DrawerPlace", tuple(t.format(color=c) for t in DRAWER_INSTRUCTIONS for c in DRAWER_COLORS),
           lambda w: _has(w, "drawer") and not _has(w, "bin", "bar", "sort"),
           _drawer_resolve, _drawer_subtasks, DRAWER_COLORS),
    Family("DrawerThenSort", DrawerThenSort.instructions,
           lambda w: _has(w, "drawer") and _has(w, "bin", "sort"),
           _drawer_sort_resolve, _drawer_sort_subtasks, ("red", "blue"), own_color_bins=True),
    Family("SortThenLift", SortThenLift.instructions,
           lambda w: _has(w, "bar") and _has(w, "bin", "cube", "sort") and not _has(w, "drawer"),
           _sort_lift_resolve, _sort_lift_subtasks, ("red",), own_color_bins=True),
)}


def slot_hints(task: str, params: Mapping) -> dict[str, str]:
    """The slots a scene fixes, from the sim episode's ``params`` (which arm is on which object's side, the
    objects' colours: the scene's layout as its cameras show it, never its progress)."""
    p = dict(params)
    if task == "SingleArmGrasp":
        return {k: p[k] for k in ("arm", "color") if k in p}
    if task == "SortCubes":
        hints = {f"{c}_arm": a for c, a in p.get("arms", {}).items()}
        return {**hints, "first": p["order"][0]} if p.get("order") else hints
    if task == "Handover":
        return {k: p[k] for k in ("src", "color") if k in p}
    if task in ("DrawerPlace", "DrawerThenSort"):
        return {k: p[k] for k in ("cube_arm", "color") if k in p}
    if task == "SortThenLift":
        return {k: p[k] for k in ("arm",) if k in p}
    return layout_hints(p)


def layout_hints(params: Mapping) -> dict[str, str]:
    """Any other task (an adaptation variant, ``sim/tasks/variants.py``): "<object>_arm" → side from
    ``params["arm_of"]`` (which arm handles which object), the arm slots the families read (``cube_arm``, ``arm``,
    ``src``, ``color``) when the task has them, and ``first`` from ``order``."""
    p = dict(params)
    hints = {k: str(p[k]) for k in ("cube_arm", "drawer_arm", "arm", "src", "color") if k in p}
    hints |= {f"{obj}_arm": str(side) for obj, side in (p.get("arm_of") or {}).items()}
    if p.get("order"):
        hints["first"] = str(p["order"][0])
    return hints


__all__ = ["DEFAULT_ARM", "FAMILIES", "Family", "layout_hints", "slot_hints"]

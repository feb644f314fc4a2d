"""Reusable phase lists for the scripted experts: pick, place, carry, release. Goals are recomputed from the live
state each control step (closed loop)."""

from __future__ import annotations

from dataclasses import replace
from typing import Callable

import numpy as np

from sim.experts.base import ArmGoal, Phase
from sim.state import SceneState

BASES = {"left": np.array([-0.469, -0.019]), "right": np.array([0.469, -0.019])}
HOVER = 0.10  # approach height above a grasp point [m]
REGRASP_OFF_CENTRE = 0.015  # a closing (or closed) gripper this far from its grasp point starts over [m]


def wrap(a: float) -> float:
    return float((a + np.pi) % (2 * np.pi) - np.pi)


def natural_yaw(arm: str, xy) -> float:
    """Yaw of a top-down gripper whose approach axis points radially away from its arm base."""
    d = np.asarray(xy[:2]) - BASES[arm]
    return float(np.arctan2(d[1], d[0]))


def grasp_yaw(arm: str, xy, object_yaw: float, period: float, flip: bool = False) -> float:
    """Closest yaw to the arm's natural one (or its reverse, ``flip``) among ``object_yaw + k * period``."""
    nat = natural_yaw(arm, xy) + (np.pi if flip else 0.0)
    k = np.round(wrap(nat - object_yaw) / period)
    return wrap(object_yaw + k * period)


def pick_phases(
    arm: str,
    body: str,
    grasp_point: Callable[[SceneState], np.ndarray] | None = None,
    period: float = np.pi / 2,
    yaw_offset: float = 0.0,
    grasp_dz: float = 0.0,
    hover: float = HOVER,
    flip: bool = False,
    regrasp: bool = False,
) -> list[Phase]:
    """approach above → descend → close until grasped. ``grasp_point`` defaults to the body origin; ``flip`` turns
    the wrist so the gripper housing (camera side) faces the arm's own base. ``regrasp``: a close that finds the
    gripper off centre (it closed beside the object or on its edge, or was pushed there) goes back to the approach
    (reopen, rise, centre, descend again) instead of closing on, and only a centred grasp counts as done for the
    approach and the descent; phase 0 of the skill must then be the approach."""
    point = grasp_point or (lambda s: s.body_pos(body))

    def yaw(s):
        return grasp_yaw(arm, point(s), s.body_yaw(body) + yaw_offset, period, flip)

    def above(s):
        goal = point(s) + [0, 0, hover]
        g = s.gripper_pos(arm)
        if np.linalg.norm(g[:2] - goal[:2]) > 0.04 and g[2] < goal[2] - 0.02:
            goal = np.array([g[0], g[1], goal[2]])  # rise first, then traverse: never drag across objects
        return {arm: ArmGoal(goal, yaw(s), 1.0, tol=0.015)}

    def at(s, grip):
        # Go down only once centred over the grasp point, so the fingers never push the object aside.
        goal = point(s) + [0, 0, grasp_dz]
        herr = np.linalg.norm(s.gripper_pos(arm)[:2] - goal[:2])
        if herr > 0.012:
            goal[2] = max(goal[2], s.gripper_pos(arm)[2])
        return {arm: ArmGoal(goal, yaw(s), grip, tol=0.006, speed=0.2)}

    def aligned(s):
        return np.linalg.norm(s.gripper_pos(arm)[:2] - point(s)[:2]) < 0.02

    grasped = lambda s: s.grasped(arm, body)  # noqa: E731

    def centred(s):
        return np.linalg.norm(s.gripper_pos(arm)[:2] - point(s)[:2]) < REGRASP_OFF_CENTRE

    held = (lambda s: grasped(s) and centred(s)) if regrasp else grasped
    close = Phase("close", lambda s: at(s, 0.0), min_steps=12, until=grasped, max_steps=40)
    if regrasp:
        close = replace(close, requires=centred, fallback=0)
    return [
        Phase("approach", above, done_if=held),
        Phase("descend", lambda s: at(s, 1.0), requires=aligned, fallback=0, done_if=held),
        close,
    ]


def carry_phase(arm: str, body: str, goal_point: Callable[[SceneState], np.ndarray], name="carry",
                yaw: Callable[[SceneState], float] | None = None, tol=0.01, speed=0.3) -> Phase:
    """Move while holding ``body`` closed; falls back to phase 0 (re-grasp) if the object slips."""

    def goals(s):
        y = yaw(s) if yaw else current_yaw(s, arm)
        return {arm: ArmGoal(goal_point(s), y, 0.0, tol=tol, speed=speed)}

    return Phase(name, goals, requires=lambda s: s.grasped(arm, body), fallback=0)


def release_phases(arm: str, up: float = 0.08) -> list[Phase]:
    """Open the gripper where it is when the release begins, then retreat upwards from there."""
    hold = {}

    def latch(s):
        hold["p"], hold["y"] = s.gripper_pos(arm), current_yaw(s, arm)

    def open_goal(s):
        return {arm: ArmGoal(hold["p"], hold["y"], 1.0, tol=0.02)}

    def up_goal(s):
        return {arm: ArmGoal(hold["p"] + [0, 0, up], hold["y"], 1.0, tol=0.015)}

    return [
        Phase("release", open_goal, min_steps=12, on_enter=latch),
        Phase("retreat", up_goal),
    ]


def current_yaw(s: SceneState, arm: str) -> float:
    z = s.gripper_mat(arm)[:, 2]  # approach-orthogonal axis; top-down R(yaw) has z = (cos yaw, sin yaw, 0)
    return float(np.arctan2(z[1], z[0]))


def place_phases(
    arm: str,
    body: str,
    target: Callable[[SceneState], np.ndarray],
    carry_height: float = 0.14,
    release_height: float = 0.05,
    period: float = np.pi / 2,
) -> list[Phase]:
    """pick ``body`` → carry above ``target`` (x, y, z of the surface) → lower → release → retreat."""

    def target_yaw(s):
        return natural_yaw(arm, target(s))

    def above(s):
        t = target(s)
        return np.array([t[0], t[1], t[2] + carry_height])

    def low(s):
        t = target(s)
        return np.array([t[0], t[1], t[2] + release_height])

    up = carry_phase(arm, body, lambda s: np.append(s.gripper_pos(arm)[:2], carry_height), name="lift", tol=0.02)
    up.done_if = lambda s: s.gripper_pos(arm)[2] > carry_height - 0.03
    return [
        *pick_phases(arm, body, period=period),
        up,
        carry_phase(arm, body, above, name="carry", yaw=target_yaw, tol=0.012),
        carry_phase(arm, body, low, name="lower", yaw=target_yaw, tol=0.008, speed=0.15),
        *release_phases(arm),
    ]



def park_goal(arm: str) -> Callable[[SceneState], dict[str, ArmGoal]]:
    """Send ``arm`` to a pose near its own base, out of the other arm's way."""
    sign = -1.0 if arm == "left" else 1.0
    point = np.array([sign * 0.28, -0.02, 0.22])
    return lambda s: {arm: ArmGoal(point, natural_yaw(arm, point), 1.0, tol=0.03)}


def with_goals(phases: list[Phase], extra: Callable[[SceneState], dict[str, ArmGoal]]) -> list[Phase]:
    """Copies of ``phases`` whose goals also command ``extra`` (e.g. the other arm holding or parking)."""
    return [replace(p, goals=_merged(extra, p.goals)) for p in phases]


def _merged(a, b):
    return lambda s: {**a(s), **b(s)}

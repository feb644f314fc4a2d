"""Expert for DualArmLift: left end, right end, then both arms rise together."""

from __future__ import annotations

import numpy as np

from sim.experts.base import ArmGoal, Phase, Skill
from sim.experts.skills import current_yaw, pick_phases
from sim.tasks.dual_arm_lift import bar_end

LIFT_TO = 0.16


def lift_skills() -> list[Skill]:
    picks = {arm: pick_phases(arm, "bar", grasp_point=lambda s, a=arm: bar_end(s, a), period=np.pi) for arm in ("left", "right")}

    def both_up(s):
        goals = {}
        for arm in ("left", "right"):
            p = s.gripper_pos(arm)
            goals[arm] = ArmGoal(np.array([p[0], p[1], LIFT_TO]), current_yaw(s, arm), 0.0, tol=0.02, speed=0.12)
        return goals

    lift = Phase("lift", both_up, requires=lambda s: s.grasped("left", "bar") and s.grasped("right", "bar"), fallback=0)
    # A lift that lost a grip restarts from the first pick phase of the arm that lost it (done phases are skipped).
    return [Skill(picks["left"]), Skill(picks["right"]), Skill(picks["left"] + picks["right"] + [lift])]



def skills(episode) -> list[Skill]:
    return lift_skills()

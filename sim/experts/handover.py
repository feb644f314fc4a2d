"""Expert for Handover: source picks the block at its near end, carries it to the middle, the destination grasps the
far end, the source lets go and backs off."""

from __future__ import annotations

import numpy as np

from sim.experts.base import ArmGoal, Phase, Skill
from sim.experts.skills import carry_phase, pick_phases, with_goals
from sim.tasks.handover import END_OFFSET, HANDOVER_POINT, block_end


def handover_skills(src: str, dst: str) -> list[Skill]:
    # The source grasps the half nearer to itself and brings the block centre to HANDOVER_POINT; the destination
    # then grasps the other half. Both hold fixed points (not "where I am now", which would drift under load).
    sign = {arm: (-1.0 if arm == "left" else 1.0) for arm in (src, dst)}
    point = {arm: HANDOVER_POINT + [sign[arm] * END_OFFSET, 0.0, 0.0] for arm in (src, dst)}
    # The source keeps its natural yaw (gripper housing towards the middle); the destination grasps with its wrist
    # turned by pi, housing towards its own base, so the two housings do not meet over the block.
    natural = {"left": 0.0, "right": np.pi}
    yaw = {src: natural[src], dst: natural[dst] + np.pi}
    pick_src = pick_phases(src, "block", grasp_point=lambda s: block_end(s, src), period=np.pi)
    bring = carry_phase(src, "block", lambda s: point[src], name="bring", yaw=lambda s: yaw[src], tol=0.012)

    def hold(arm, grip):
        return lambda s: {arm: ArmGoal(point[arm], yaw[arm], grip, tol=1.0)}

    pick_dst = with_goals(
        pick_phases(dst, "block", grasp_point=lambda s: block_end(s, dst), period=np.pi, hover=0.05, flip=True),
        hold(src, 0.0),
    )

    def back_off(s):
        away = point[src] + [sign[src] * 0.12, 0.0, 0.05]
        return {src: ArmGoal(away, yaw[src], 1.0, tol=0.02), **hold(dst, 0.0)(s)}

    release = [Phase("release", lambda s: {**hold(src, 1.0)(s), **hold(dst, 0.0)(s)}, min_steps=15),
               Phase("back_off", back_off)]
    return [Skill(pick_src), Skill(pick_src + [bring]), Skill(pick_dst), Skill(release)]


def skills(episode) -> list[Skill]:
    return handover_skills(episode.params["src"], episode.params["dst"])

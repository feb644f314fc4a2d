"""Expert registry: task name → function building one skill per subtask from the episode drawn at reset."""

from __future__ import annotations

from sim.errors import UnknownTaskError
from sim.experts import drawer, dual_arm_lift, handover, long_horizon, single_arm_grasp, sort_cubes, variants
from sim.experts.base import ArmGoal, ExpertConfig, Phase, ScriptedExpert, Skill

SKILLS = {
    "SingleArmGrasp": single_arm_grasp.skills,
    "SortCubes": sort_cubes.skills,
    "DualArmLift": dual_arm_lift.skills,
    "Handover": handover.skills,
    "DrawerPlace": drawer.skills,
    "DrawerThenSort": long_horizon.drawer_then_sort,
    "SortThenLift": long_horizon.sort_then_lift,
    # adaptation variants (sim/tasks/variants.py)
    "SortCubesSwapped": variants.sort_cubes_swapped,
    "SortThenDrawer": variants.sort_then_drawer,
    "LiftCubeHigh": single_arm_grasp.skills,  # its episode names a higher lift goal
}

# experts whose grasps start over when they close off centre (``pick_phases(regrasp=True)``): the tasks a grasp fault
# (``sim.experts.runner.grasp_fault``) can be injected into during data generation
REGRASPING = frozenset({"SingleArmGrasp", "LiftCubeHigh"})


def make_expert(env, config: ExpertConfig | None = None) -> ScriptedExpert:
    """An expert for the episode ``env`` was last reset to."""
    name = env.task.name
    if name not in SKILLS:
        raise UnknownTaskError(name, list(SKILLS))
    return ScriptedExpert(env, SKILLS[name](env.episode), config)


__all__ = ["ArmGoal", "ExpertConfig", "Phase", "REGRASPING", "SKILLS", "ScriptedExpert", "Skill", "make_expert"]

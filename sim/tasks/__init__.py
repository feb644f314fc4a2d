"""Task registry: name → task class. One file per task family.

``list_tasks()`` is the suite (what data generation, the default library and ``--task all`` iterate);
``list_variants()`` the adaptation variants (``variants.py``: tasks no training config includes, for
``icivla eval adapt``). ``REGISTRY`` / ``make_task`` know both."""

from __future__ import annotations

from sim.errors import UnknownTaskError
from sim.tasks.base import Episode, Progress, Subtask, Task
from sim.tasks.drawer import DrawerPlace
from sim.tasks.dual_arm_lift import DualArmLift
from sim.tasks.handover import Handover
from sim.tasks.long_horizon import DrawerThenSort, SortThenLift
from sim.tasks.single_arm_grasp import SingleArmGrasp
from sim.tasks.sort_cubes import SortCubes
from sim.tasks.variants import VARIANTS

SUITE: dict[str, type[Task]] = {
    cls.name: cls
    for cls in (
        SingleArmGrasp,
        SortCubes,
        DualArmLift,
        Handover,
        DrawerPlace,
        DrawerThenSort,
        SortThenLift,
    )
}
VARIANT_TASKS: dict[str, type[Task]] = {cls.name: cls for cls in VARIANTS}
REGISTRY: dict[str, type[Task]] = {**SUITE, **VARIANT_TASKS}


def list_variants() -> list[str]:
    """The adaptation variants (in no training or generation config)."""
    return list(VARIANT_TASKS)


def list_tasks() -> list[str]:
    """The task suite (the adaptation variants are not in it: ``list_variants``)."""
    return list(SUITE)


def make_task(name: str, config: dict | None = None) -> Task:
    if name not in REGISTRY:
        raise UnknownTaskError(name, list(REGISTRY))
    return REGISTRY[name](config)


__all__ = ["Episode", "Progress", "REGISTRY", "SUITE", "Subtask", "Task", "VARIANT_TASKS", "list_tasks", "list_variants",
           "make_task"]

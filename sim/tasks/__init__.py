"""Task registry: name → task class. One file per task family."""

from __future__ import annotations

from sim.errors import UnknownTaskError
from sim.tasks.base import Episode, Progress, Subtask, Task
from sim.tasks.drawer import DrawerPlace
from sim.tasks.dual_arm_lift import DualArmLift
from sim.tasks.handover import Handover
from sim.tasks.long_horizon import DrawerThenSort, SortThenLift
from sim.tasks.single_arm_grasp import SingleArmGrasp
from sim.tasks.sort_cubes import SortCubes

REGISTRY: dict[str, type[Task]] = {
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


def list_tasks() -> list[str]:
    return list(REGISTRY)


def make_task(name: str, config: dict | None = None) -> Task:
    if name not in REGISTRY:
        raise UnknownTaskError(name, list(REGISTRY))
    return REGISTRY[name](config)


__all__ = ["Episode", "Progress", "REGISTRY", "Subtask", "Task", "list_tasks", "make_task"]

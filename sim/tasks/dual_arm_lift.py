"""Dual-arm grasp: lift a long bar with both grippers, one at each end, keeping it level."""

from __future__ import annotations

import numpy as np

from sim.objects import COLORS, add_free_box
from sim.tasks.base import Episode, Subtask, Task

BAR_HALF = (0.17, 0.015, 0.015)
GRASP_OFFSET = 0.13  # grasp points along the bar from its centre [m]
LIFT_Z = 0.09
INSTRUCTIONS = (
    "lift the bar with both arms",
    "pick up the long bar using both grippers",
    "raise the bar off the table with two hands",
)


def default_config() -> dict:
    return {"x_range": (-0.03, 0.03), "y_range": (-0.1, 0.08), "yaw_range": (-0.3, 0.3)}


def bar_end(s, side: str) -> np.ndarray:
    """World position of the left (-x) or right (+x) grasp point of the bar."""
    m = s.data.xmat[s.model.body("bar").id].reshape(3, 3)
    sign = -1.0 if side == "left" else 1.0
    return s.body_pos("bar") + sign * GRASP_OFFSET * m[:, 0]


def level(s, max_tilt=0.25) -> bool:
    m = s.data.xmat[s.model.body("bar").id].reshape(3, 3)
    return abs(m[2, 0]) < np.sin(max_tilt)


class DualArmLift(Task):
    name = "DualArmLift"
    max_steps = 500
    description = "Grasp a 34 cm bar at both ends, one gripper each, and lift it level."

    default_config = staticmethod(default_config)

    def add_objects(self, spec) -> None:
        add_free_box(spec, "bar", BAR_HALF, COLORS["green"], mass=0.12)

    def reset(self, rng, state) -> Episode:
        c = self.config
        self.set_free_pose(state, "bar", (rng.uniform(*c["x_range"]), rng.uniform(*c["y_range"]), BAR_HALF[2]),
                           rng.uniform(*c["yaw_range"]))
        return Episode(self.pick(rng, INSTRUCTIONS), self.subtasks(), {})

    @staticmethod
    def subtasks() -> list[Subtask]:
        return [
            Subtask("grasp_left_end", "grasp the left end of the bar with the left gripper",
                    lambda s: s.grasped("left", "bar")),
            Subtask("grasp_right_end", "grasp the right end of the bar with the right gripper",
                    lambda s: s.grasped("left", "bar") and s.grasped("right", "bar")),
            Subtask("lift_bar", "lift the bar with both arms",
                    lambda s: s.grasped("left", "bar") and s.grasped("right", "bar")
                    and s.body_pos("bar")[2] > LIFT_Z and level(s)),
        ]

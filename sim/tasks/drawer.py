"""Drawer placement: open the drawer, put the cube inside, close the drawer."""

from __future__ import annotations

import numpy as np

from sim.objects import COLORS
from sim.tasks.base import Episode, Subtask, Task
from sim.tasks.bin_place import CUBE_HALF, add_cube
from sim.tasks.predicates import released
from sim.objects import add_drawer

DRAWER_TRAVEL = 0.12
TRAY_HALF = (0.075, 0.09)  # tray inner half extents [m], see objects.add_drawer
HANDLE_OFFSET = np.array([0.0, -0.118, 0.065])  # grasp point on the handle post, tray frame
OPEN_AT, CLOSED_AT = 0.09, 0.012
INSTRUCTIONS = (
    "open the drawer, put the {color} cube inside and close it",
    "put the {color} cube in the drawer and shut the drawer",
    "store the {color} cube in the drawer, then close the drawer",
)


def default_config() -> dict:
    return {"drawer_x": (-0.04, 0.04), "drawer_y": (0.16, 0.19), "cube_x": (0.12, 0.22), "cube_y": (-0.15, -0.07)}


def slide(s) -> float:
    return s.joint_qpos("drawer_slide")


def handle_point(s) -> np.ndarray:
    return s.body_pos("drawer") + HANDLE_OFFSET


def drop_point(s) -> np.ndarray:
    """Where a cube goes in the open drawer: the front part of the tray, clear of the cabinet top; floor height."""
    return s.body_pos("drawer") + np.array([0.0, -0.045, 0.012])


def cube_in_drawer(s, cube: str = "cube") -> bool:
    p, t = s.body_pos(cube), s.body_pos("drawer")
    inside = abs(p[0] - t[0]) < TRAY_HALF[0] - 0.01 and abs(p[1] - t[1]) < TRAY_HALF[1] - 0.01 and p[2] < 0.06
    return bool(inside and released(s, cube) and s.body_speed(cube) < 0.05)


def drawer_subtasks(drawer_arm: str, cube_arm: str, color: str, cube: str = "cube") -> list[Subtask]:
    return [
        Subtask("open_drawer", f"open the drawer with the {drawer_arm} gripper",
                lambda s: slide(s) > OPEN_AT and released(s, "drawer")),
        Subtask("place_in_drawer", f"put the {color} cube in the drawer with the {cube_arm} gripper",
                lambda s: cube_in_drawer(s, cube)),
        Subtask("close_drawer", f"close the drawer with the {drawer_arm} gripper",
                lambda s: slide(s) < CLOSED_AT and cube_in_drawer(s, cube) and released(s, "drawer")),
    ]


def add_drawer_scene(spec) -> None:
    add_drawer(spec, "drawer", (0.0, 0.17), travel=DRAWER_TRAVEL)


def place_drawer(state, rng, config) -> None:
    b = state.model.body("drawer_cabinet").id
    state.model.body_pos[b][:2] = (rng.uniform(*config["drawer_x"]), rng.uniform(*config["drawer_y"]))


class DrawerPlace(Task):
    name = "DrawerPlace"
    max_steps = 1100
    description = "Open the drawer, put the cube inside, close the drawer."

    default_config = staticmethod(default_config)

    def add_objects(self, spec) -> None:
        add_drawer_scene(spec)
        add_cube(spec, "cube", "red")

    def reset(self, rng, state) -> Episode:
        c = self.config
        place_drawer(state, rng, c)
        cube_arm = self.pick(rng, ("left", "right"))
        drawer_arm = "right" if cube_arm == "left" else "left"
        sx = -1.0 if cube_arm == "left" else 1.0
        self.set_free_pose(state, "cube", (sx * rng.uniform(*c["cube_x"]), rng.uniform(*c["cube_y"]), CUBE_HALF),
                           rng.uniform(-0.7, 0.7))
        color = self.pick(rng, ("red", "blue", "green"))
        state.model.geom("cube_geom").rgba[:] = COLORS[color]
        instr = self.pick(rng, INSTRUCTIONS).format(color=color)
        return Episode(instr, drawer_subtasks(drawer_arm, cube_arm, color),
                       {"drawer_arm": drawer_arm, "cube_arm": cube_arm, "cube": "cube"})

"""Adaptation variants: tasks that no training or generation config includes, for the test-time adaptation
experiment (``icivla eval adapt``). Each is a known family changed in one way a policy trained on the suite never saw:

- ``SortCubesSwapped``: SortCubes with the colour→bin mapping swapped — the red cube goes into the *blue* bin and
  the blue cube into the *red* bin. The bin each cube goes to stands on that cube's side (so one arm still does
  each placement), i.e. every scene shows the bins' colours the other way round from SortCubes'.
- ``SortThenDrawer``: DrawerThenSort's subtasks in a new order — the blue cube into the blue bin first, and then the
  red cube into the drawer and the drawer closed.

They are in ``sim.tasks.REGISTRY`` (``make_task`` builds them, the API and teleop accept them) but not in
``list_tasks()``, the suite every default (data generation, the default library, ``--task all``) iterates.
``params["arm_of"]`` says which arm handles which object (its side of the table, as the overhead camera shows).
"""

from __future__ import annotations

from sim.tasks.base import Episode, Subtask, Task
from sim.tasks.bin_place import CUBE_HALF, add_color_bin, add_cube, cube_in_bin, move_bin
from sim.tasks.drawer import add_drawer_scene, drawer_subtasks, place_drawer
from sim.tasks.sort_cubes import COLORS_USED, default_config as sort_default_config


def other_color(color: str) -> str:
    return COLORS_USED[1] if color == COLORS_USED[0] else COLORS_USED[0]


class SortCubesSwapped(Task):
    name = "SortCubesSwapped"
    variant_of = "SortCubes"
    max_steps = 700
    description = "Put the red cube in the blue bin and the blue cube in the red bin (the swapped mapping)."
    instructions = (
        "put the {a} cube in the {b} bin and then the {b} cube in the {a} bin",
        "place the {a} cube into the {b} bin, then the {b} cube into the {a} bin",
    )

    default_config = staticmethod(sort_default_config)

    def add_objects(self, spec) -> None:
        for c in COLORS_USED:
            add_cube(spec, f"{c}_cube", c)
            add_color_bin(spec, f"{c}_bin", c)

    def reset(self, rng, state) -> Episode:
        c = self.config
        sides = dict(zip(COLORS_USED, self.pick(rng, (("left", "right"), ("right", "left")))))
        for color, arm in sides.items():  # the cube's side; the bin of the other colour stands beside it
            sx = -1.0 if arm == "left" else 1.0
            move_bin(state, f"{other_color(color)}_bin", (sx * rng.uniform(*c["bin_x"]), rng.uniform(*c["bin_y"])))
            self.set_free_pose(state, f"{color}_cube", (sx * rng.uniform(*c["cube_x"]), rng.uniform(*c["cube_y"]),
                                                         CUBE_HALF), rng.uniform(-0.7, 0.7))
        order = list(COLORS_USED) if rng.random() < 0.5 else list(reversed(COLORS_USED))
        subtasks = [
            Subtask(f"place_{col}_in_{other_color(col)}",
                    f"put the {col} cube in the {other_color(col)} bin with the {sides[col]} gripper",
                    lambda s, col=col: cube_in_bin(s, f"{col}_cube", f"{other_color(col)}_bin"))
            for col in order
        ]
        instr = self.pick(rng, self.instructions).format(a=order[0], b=order[1])
        return Episode(instr, subtasks, {"order": order, "arms": sides,
                                         "targets": {col: f"{other_color(col)}_bin" for col in COLORS_USED},
                                         "arm_of": dict(sides)})


class SortThenDrawer(Task):
    name = "SortThenDrawer"
    variant_of = "DrawerThenSort"
    max_steps = 1400
    description = "Put the blue cube in the blue bin, and then put the red cube in the drawer and close it."
    instructions = (
        "put the blue cube in the blue bin, and then put the red cube in the drawer and close it",
        "first drop the blue cube into the blue bin, then store the red cube in the drawer and shut it",
    )

    @staticmethod
    def default_config() -> dict:
        return {"drawer_x": (-0.03, 0.03), "drawer_y": (0.17, 0.19)}

    def add_objects(self, spec) -> None:
        add_drawer_scene(spec)
        add_cube(spec, "red_cube", "red")
        add_cube(spec, "blue_cube", "blue")
        add_color_bin(spec, "blue_bin", "blue")

    def reset(self, rng, state) -> Episode:
        # DrawerThenSort's layout: the red cube on the cube arm's side, the blue cube and its bin on the drawer arm's
        place_drawer(state, rng, self.config)
        cube_arm = self.pick(rng, ("left", "right"))
        drawer_arm = "right" if cube_arm == "left" else "left"
        sc, sd = (-1.0 if cube_arm == "left" else 1.0), (-1.0 if drawer_arm == "left" else 1.0)
        self.set_free_pose(state, "red_cube", (sc * rng.uniform(0.12, 0.22), rng.uniform(-0.15, -0.07), CUBE_HALF),
                           rng.uniform(-0.7, 0.7))
        self.set_free_pose(state, "blue_cube", (sd * rng.uniform(0.16, 0.24), rng.uniform(-0.16, -0.1), CUBE_HALF),
                           rng.uniform(-0.7, 0.7))
        move_bin(state, "blue_bin", (sd * rng.uniform(0.22, 0.27), rng.uniform(0.04, 0.1)))
        subtasks = [
            Subtask("place_blue", f"put the blue cube in the blue bin with the {drawer_arm} gripper",
                    lambda s: cube_in_bin(s, "blue_cube", "blue_bin")),
            *drawer_subtasks(drawer_arm, cube_arm, "red", cube="red_cube"),
        ]
        return Episode(self.pick(rng, self.instructions), subtasks,
                       {"drawer_arm": drawer_arm, "cube_arm": cube_arm,
                        "arm_of": {"blue": drawer_arm, "drawer": drawer_arm, "red": cube_arm}})


VARIANTS: tuple[type[Task], ...] = (SortCubesSwapped, SortThenDrawer)

__all__ = ["SortCubesSwapped", "SortThenDrawer", "VARIANTS", "other_color"]

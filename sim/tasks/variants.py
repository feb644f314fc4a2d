"""Adaptation variants: tasks that no training or generation config includes, for the test-time adaptation
experiment (``icivla eval adapt``). Each is a known family changed in one way a policy trained on the suite never saw:

- ``SortCubesSwapped``: SortCubes with the colour→bin mapping swapped — the red cube goes into the *blue* bin and
  the blue cube into the *red* bin. The bin each cube goes to stands on that cube's side (so one arm still does
  each placement), i.e. every scene shows the bins' colours the other way round from SortCubes'.
- ``SortThenDrawer``: DrawerThenSort's subtasks in a new order — the blue cube into the blue bin first, and then the
  red cube into the drawer and the drawer closed.
- ``LiftCubeHigh``: SingleArmGrasp (same layout draws, seed for seed; the cube always red) with a new place target:
  the cube is lifted until its centre is above ``HIGH_LIFT_Z`` (0.20 m) instead of SingleArmGrasp's 0.10 m. Every
  SingleArmGrasp recording ends the moment the cube passes 0.10 m, so a policy trained on them has never seen a
  cube held higher: the new height can come only from the demos. The colour is fixed so that five demos cover every
  instruction text the variant writes (the planner copies a demo's subtasks only when their colour agrees).

They are in ``sim.tasks.REGISTRY`` (``make_task`` builds them, the API and teleop accept them) but not in
``list_tasks()``, the suite every default (data generation, the default library, ``--task all``) iterates.
``params["arm_of"]`` says which arm handles which object (its side of the table, as the overhead camera shows).
"""

from __future__ import annotations

from sim.objects import COLORS
from sim.tasks.base import Episode, Subtask, Task
from sim.tasks.bin_place import CUBE_HALF, add_color_bin, add_cube, cube_in_bin, move_bin
from sim.tasks.drawer import drawer_subtasks
from sim.tasks.long_horizon import DrawerThenSort
from sim.tasks.single_arm_grasp import SingleArmGrasp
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


class SortThenDrawer(DrawerThenSort):
    """DrawerThenSort's scene (same layout draws, seed for seed) with its subtasks in a new order."""

    name = "SortThenDrawer"
    variant_of = "DrawerThenSort"
    description = "Put the blue cube in the blue bin, and then put the red cube in the drawer and close it."
    instructions = (
        "put the blue cube in the blue bin, and then put the red cube in the drawer and close it",
        "first drop the blue cube into the blue bin, then store the red cube in the drawer and shut it",
    )

    def subtasks(self, drawer_arm: str, cube_arm: str) -> list[Subtask]:
        return [self.place_blue(drawer_arm), *drawer_subtasks(drawer_arm, cube_arm, "red", cube="red_cube")]

    def params(self, drawer_arm: str, cube_arm: str) -> dict:
        return super().params(drawer_arm, cube_arm) | {
            "arm_of": {"blue": drawer_arm, "drawer": drawer_arm, "red": cube_arm}}


HIGH_LIFT_Z = 0.20  # cube centre height that counts as lifted high [m] (SingleArmGrasp: 0.10)


class LiftCubeHigh(SingleArmGrasp):
    """SingleArmGrasp's scene with the red cube, to be lifted twice as high (the subtask "lift the red cube high")."""

    name = "LiftCubeHigh"
    variant_of = "SingleArmGrasp"
    max_steps = 360
    description = "Pick up the red cube with one gripper and lift it high (its centre above 20 cm)."
    instructions = (
        "pick up the red cube and lift it high",
        "raise the red cube high above the table",
    )

    def reset(self, rng, state) -> Episode:
        ep = super().reset(rng, state)  # the same draws as SingleArmGrasp's, so seed for seed the same layout
        state.model.geom("cube_geom").rgba[:] = COLORS["red"]
        arm, cube = ep.params["arm"], ep.params["cube"]
        subtasks = [
            Subtask("reach_cube", f"move the {arm} gripper above the red cube", ep.subtasks[0].done),
            Subtask("grasp_cube", f"grasp the red cube with the {arm} gripper", ep.subtasks[1].done),
            Subtask("lift_cube_high", "lift the red cube high",
                    lambda s: s.grasped(arm, cube) and s.body_pos(cube)[2] > HIGH_LIFT_Z),
        ]
        return Episode(self.pick(rng, self.instructions), subtasks,
                       ep.params | {"color": "red", "lift_goal_z": HIGH_LIFT_Z + 0.06,  # the expert lifts 6 cm past it
                                    "arm_of": {"red": arm}})


VARIANTS: tuple[type[Task], ...] = (SortCubesSwapped, SortThenDrawer, LiftCubeHigh)

__all__ = ["HIGH_LIFT_Z", "LiftCubeHigh", "SortCubesSwapped", "SortThenDrawer", "VARIANTS", "other_color"]

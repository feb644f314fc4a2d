"""Long-horizon compositions in the style of LIBERO-Long ("… and then …"): ordered chains of other tasks' subtasks."""

from __future__ import annotations

from sim.objects import COLORS, add_free_box
from sim.tasks.base import Episode, Subtask, Task
from sim.tasks.bin_place import CUBE_HALF, add_color_bin, add_cube, cube_in_bin, move_bin
from sim.tasks.drawer import add_drawer_scene, drawer_subtasks, place_drawer
from sim.tasks.dual_arm_lift import BAR_HALF, DualArmLift


class DrawerThenSort(Task):
    name = "DrawerThenSort"
    max_steps = 1400
    description = "Put the red cube in the drawer and close it, and then put the blue cube in the blue bin."
    instructions = (
        "put the red cube in the drawer and close it, and then put the blue cube in the blue bin",
        "store the red cube in the drawer, shut it, then drop the blue cube into the blue bin",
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
        cube_arm, drawer_arm = self.layout(rng, state)
        subtasks = self.subtasks(drawer_arm, cube_arm)
        return Episode(self.pick(rng, self.instructions), subtasks, self.params(drawer_arm, cube_arm))

    def layout(self, rng, state) -> tuple[str, str]:
        """Drawer, cubes and bin placed; the red cube on the cube arm's side, the blue cube and its bin on the drawer
        arm's. Returns (cube_arm, drawer_arm)."""
        place_drawer(state, rng, self.config)
        cube_arm = self.pick(rng, ("left", "right"))
        drawer_arm = "right" if cube_arm == "left" else "left"
        sc, sd = (-1.0 if cube_arm == "left" else 1.0), (-1.0 if drawer_arm == "left" else 1.0)
        self.set_free_pose(state, "red_cube", (sc * rng.uniform(0.12, 0.22), rng.uniform(-0.15, -0.07), CUBE_HALF),
                           rng.uniform(-0.7, 0.7))
        self.set_free_pose(state, "blue_cube", (sd * rng.uniform(0.16, 0.24), rng.uniform(-0.16, -0.1), CUBE_HALF),
                           rng.uniform(-0.7, 0.7))
        move_bin(state, "blue_bin", (sd * rng.uniform(0.22, 0.27), rng.uniform(0.04, 0.1)))
        return cube_arm, drawer_arm

    @staticmethod
    def place_blue(drawer_arm: str) -> Subtask:
        return Subtask("place_blue", f"put the blue cube in the blue bin with the {drawer_arm} gripper",
                       lambda s: cube_in_bin(s, "blue_cube", "blue_bin"))

    def subtasks(self, drawer_arm: str, cube_arm: str) -> list[Subtask]:
        return drawer_subtasks(drawer_arm, cube_arm, "red", cube="red_cube") + [self.place_blue(drawer_arm)]

    def params(self, drawer_arm: str, cube_arm: str) -> dict:
        return {"drawer_arm": drawer_arm, "cube_arm": cube_arm}


class SortThenLift(Task):
    name = "SortThenLift"
    max_steps = 1000
    description = "Put the red cube in the red bin, and then lift the bar with both arms."
    instructions = (
        "put the red cube in the red bin and then lift the bar with both arms",
        "first drop the red cube into the red bin, then raise the bar using both grippers",
    )

    def add_objects(self, spec) -> None:
        add_cube(spec, "red_cube", "red")
        add_color_bin(spec, "red_bin", "red")
        add_free_box(spec, "bar", BAR_HALF, COLORS["green"], mass=0.12)

    def reset(self, rng, state) -> Episode:
        arm = self.pick(rng, ("left", "right"))
        sx = -1.0 if arm == "left" else 1.0
        # Cube in front, bin behind it (as in SortCubes), the bar at the front edge: open fingers clear everything.
        self.set_free_pose(state, "red_cube", (sx * rng.uniform(0.12, 0.22), rng.uniform(-0.10, -0.04), CUBE_HALF),
                           rng.uniform(-0.7, 0.7))
        move_bin(state, "red_bin", (sx * rng.uniform(0.16, 0.24), rng.uniform(0.08, 0.14)))
        self.set_free_pose(state, "bar", (rng.uniform(-0.03, 0.03), rng.uniform(-0.22, -0.19), BAR_HALF[2]),
                           rng.uniform(-0.08, 0.08))
        lift = DualArmLift.subtasks()
        subtasks = [
            Subtask("place_red", f"put the red cube in the red bin with the {arm} gripper",
                    lambda s: cube_in_bin(s, "red_cube", "red_bin")),
            *lift,
        ]
        return Episode(self.pick(rng, self.instructions), subtasks, {"arm": arm})

"""Object sorting: a red and a blue cube into the bins of matching colour, in the order the instruction gives."""

from __future__ import annotations

from sim.tasks.base import Episode, Subtask, Task
from sim.tasks.bin_place import CUBE_HALF, add_color_bin, add_cube, cube_in_bin, move_bin

COLORS_USED = ("red", "blue")
INSTRUCTIONS = (
    "put the {a} cube in the {a} bin and then the {b} cube in the {b} bin",
    "sort the cubes by colour, {a} first",
    "place the {a} cube into the {a} bin, then the {b} cube into the {b} bin",
)


def default_config() -> dict:
    return {"bin_x": (0.16, 0.24), "bin_y": (0.08, 0.14), "cube_x": (0.08, 0.22), "cube_y": (-0.14, -0.04)}


class SortCubes(Task):
    name = "SortCubes"
    max_steps = 700
    description = "Sort a red and a blue cube into the bins of matching colour, in the given order."

    default_config = staticmethod(default_config)

    def add_objects(self, spec) -> None:
        for c in COLORS_USED:
            add_cube(spec, f"{c}_cube", c)
            add_color_bin(spec, f"{c}_bin", c)

    def reset(self, rng, state) -> Episode:
        c = self.config
        sides = dict(zip(COLORS_USED, self.pick(rng, (("left", "right"), ("right", "left")))))
        for color, arm in sides.items():
            sx = -1.0 if arm == "left" else 1.0
            move_bin(state, f"{color}_bin", (sx * rng.uniform(*c["bin_x"]), rng.uniform(*c["bin_y"])))
            self.set_free_pose(state, f"{color}_cube", (sx * rng.uniform(*c["cube_x"]), rng.uniform(*c["cube_y"]),
                                                         CUBE_HALF), rng.uniform(-0.7, 0.7))
        order = list(COLORS_USED) if rng.random() < 0.5 else list(reversed(COLORS_USED))
        subtasks = [
            Subtask(f"place_{col}", f"put the {col} cube in the {col} bin with the {sides[col]} gripper",
                    lambda s, col=col: cube_in_bin(s, f"{col}_cube", f"{col}_bin"))
            for col in order
        ]
        instr = self.pick(rng, INSTRUCTIONS).format(a=order[0], b=order[1])
        return Episode(instr, subtasks, {"order": order, "arms": sides})

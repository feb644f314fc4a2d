"""Single-arm grasp: pick up a cube with the arm on its side of the table and lift it."""

from __future__ import annotations

from sim.objects import COLORS, add_free_box
from sim.tasks.base import Episode, Subtask, Task
from sim.tasks.predicates import above

CUBE_HALF = 0.02
LIFT_Z = 0.10  # cube centre height that counts as lifted [m]
COLOR_CHOICES = ("red", "blue", "green")

INSTRUCTIONS = (
    "pick up the {color} cube",
    "grab the {color} cube and lift it",
    "lift the {color} cube off the table",
)


def default_config() -> dict:
    return {"x_range": (0.12, 0.28), "y_range": (-0.12, 0.12), "yaw_range": (-0.6, 0.6)}


class SingleArmGrasp(Task):
    name = "SingleArmGrasp"
    max_steps = 300
    description = "Pick up a cube with one gripper and lift it 8 cm."

    default_config = staticmethod(default_config)

    def add_objects(self, spec) -> None:
        add_free_box(spec, "cube", (CUBE_HALF,) * 3, COLORS["red"])

    def reset(self, rng, state) -> Episode:
        c = self.config
        arm = self.pick(rng, ("left", "right"))
        side = -1.0 if arm == "left" else 1.0
        x = side * rng.uniform(*c["x_range"])
        y = rng.uniform(*c["y_range"])
        self.set_free_pose(state, "cube", (x, y, CUBE_HALF), rng.uniform(*c["yaw_range"]))
        color = self.pick(rng, COLOR_CHOICES)
        state.model.geom("cube_geom").rgba[:] = COLORS[color]
        cube = "cube"
        subtasks = [
            Subtask("reach_cube", f"move the {arm} gripper above the {color} cube",
                    lambda s: above(s, arm, cube)),
            Subtask("grasp_cube", f"grasp the {color} cube with the {arm} gripper",
                    lambda s: s.grasped(arm, cube)),
            Subtask("lift_cube", f"lift the {color} cube", lambda s: s.grasped(arm, cube) and s.body_pos(cube)[2] > LIFT_Z),
        ]
        instr = self.pick(rng, INSTRUCTIONS).format(color=color)
        return Episode(instr, subtasks, {"arm": arm, "cube": cube, "color": color})


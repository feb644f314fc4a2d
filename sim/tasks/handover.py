"""Dual-arm handover: one gripper picks a block up and hands it to the other gripper in mid-air."""

from __future__ import annotations

import numpy as np

from sim.objects import COLORS, add_free_box
from sim.tasks.base import Episode, Subtask, Task
from sim.tasks.predicates import lifted

BLOCK_HALF = (0.13, 0.015, 0.02)
END_OFFSET = 0.10  # grasp points along the block from its centre [m]
HANDOVER_POINT = np.array([0.0, -0.02, 0.16])
INSTRUCTIONS = (
    "hand the {color} block from the {src} gripper to the {dst} gripper",
    "pass the {color} block over to the {dst} arm",
    "transfer the {color} block from the {src} hand to the {dst} hand",
)


def default_config() -> dict:
    return {"x_range": (0.15, 0.22), "y_range": (-0.12, 0.06), "yaw_range": (-0.4, 0.4)}


def block_end(s, side: str) -> np.ndarray:
    """The grasp point on the block's -x ("left") or +x ("right") half."""
    m = s.data.xmat[s.model.body("block").id].reshape(3, 3)
    sign = -1.0 if side == "left" else 1.0
    return s.body_pos("block") + sign * END_OFFSET * m[:, 0]


def near_handover_point(s, body="block", tol=0.06) -> bool:
    return bool(np.linalg.norm(s.body_pos(body) - HANDOVER_POINT) < tol)


class Handover(Task):
    name = "Handover"
    max_steps = 700
    description = "Pick a block up with one gripper and hand it over to the other in mid-air."

    default_config = staticmethod(default_config)

    def add_objects(self, spec) -> None:
        add_free_box(spec, "block", BLOCK_HALF, COLORS["yellow"], mass=0.05)

    def reset(self, rng, state) -> Episode:
        c = self.config
        src = self.pick(rng, ("left", "right"))
        dst = "right" if src == "left" else "left"
        sx = -1.0 if src == "left" else 1.0
        self.set_free_pose(state, "block", (sx * rng.uniform(*c["x_range"]), rng.uniform(*c["y_range"]),
                                            BLOCK_HALF[2]), rng.uniform(*c["yaw_range"]))
        color = self.pick(rng, ("yellow", "red", "blue"))
        state.model.geom("block_geom").rgba[:] = COLORS[color]
        subtasks = handover_subtasks(src, dst, color)
        instr = self.pick(rng, INSTRUCTIONS).format(color=color, src=src, dst=dst)
        return Episode(instr, subtasks, {"src": src, "dst": dst, "color": color})


def handover_subtasks(src: str, dst: str, color: str) -> list[Subtask]:
    return [
        Subtask("grasp_block", f"grasp the {color} block with the {src} gripper", lambda s: s.grasped(src, "block")),
        Subtask("bring_to_middle", f"lift the {color} block to the middle of the table",
                lambda s: lifted(s, src, "block", 0.1) and near_handover_point(s)),
        Subtask("receive_block", f"grasp the {color} block with the {dst} gripper",
                lambda s: s.grasped(dst, "block") and s.grasped(src, "block")),
        Subtask("release_block", f"release the {color} block from the {src} gripper",
                lambda s: lifted(s, dst, "block", 0.1) and not any(s.touching(src, "block").values())),
    ]

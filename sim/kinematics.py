"""Forward kinematics of both grippers: joint vectors → gripper positions in the robot base frame, no physics step.

    fk = GripperFK()
    fk(proprio)            # (14,) joints + grippers → (2, 3) [m], rows left, right (the grippers' openings are ignored)
    fk.batch(actions)      # (N, 14) → (N, 2, 3)

The model is the bare scene (no task objects), compiled once; the same gripper sites the tasks and episodes use
(``SceneState.gripper_positions_base``).
"""

from __future__ import annotations

import mujoco
import numpy as np

from sim.constants import ACTION_DIM, ARM_OFFSET, ARMS
from sim.scene import SceneConfig, compile_scene
from sim.state import SceneState


class GripperFK:
    def __init__(self, config: SceneConfig | None = None):
        model = compile_scene(config or SceneConfig(render_fast=True))
        self.state = SceneState(model, mujoco.MjData(model))

    def __call__(self, q) -> np.ndarray:
        q = np.asarray(q, np.float64)
        if q.shape != (ACTION_DIM,):
            raise ValueError(f"expected a ({ACTION_DIM},) joint vector, got shape {q.shape}")
        st = self.state
        for arm in ARMS:
            off = ARM_OFFSET[arm]
            st.set_arm_qpos(arm, q[off:off + 6])
        mujoco.mj_kinematics(st.model, st.data)
        return st.gripper_positions_base().astype(np.float64)

    def batch(self, qs) -> np.ndarray:
        return np.stack([self(q) for q in np.asarray(qs, np.float64).reshape(-1, ACTION_DIM)])


__all__ = ["GripperFK"]

"""Forward kinematics of both grippers: joint vectors → gripper positions in the robot base frame, no physics step.

    fk = GripperFK()
    fk(proprio)            # (14,) joints + grippers → (2, 3) [m], rows left, right (the grippers' openings are ignored)
    fk.batch(actions)      # (N, 14) → (N, 2, 3)

``GripperKinematics`` adds orientations and IK along a sequence of poses.

The model is the bare scene (no task objects), compiled once; the same gripper sites the tasks and episodes use
(``SceneState.gripper_positions_base``).
"""

from __future__ import annotations

import mujoco
import numpy as np

from sim.constants import ACTION_DIM, ARM_OFFSET, ARMS
from sim.ik import BimanualIK, IKConfig
from sim.scene import SceneConfig, compile_scene
from sim.state import SceneState


class GripperFK:
    def __init__(self, config: SceneConfig | None = None):
        model = compile_scene(config or SceneConfig(render_fast=True))
        self.state = SceneState(model, mujoco.MjData(model))

    def _set(self, q) -> None:
        """Write the (14,) joint vector's arm joints into the scratch state and run forward kinematics."""
        q = np.asarray(q, np.float64)
        if q.shape != (ACTION_DIM,):
            raise ValueError(f"expected a ({ACTION_DIM},) joint vector, got shape {q.shape}")
        for arm in ARMS:
            off = ARM_OFFSET[arm]
            self.state.set_arm_qpos(arm, q[off:off + 6])
        mujoco.mj_kinematics(self.state.model, self.state.data)

    def __call__(self, q) -> np.ndarray:
        self._set(q)
        return self.state.gripper_positions_base().astype(np.float64)

    def batch(self, qs) -> np.ndarray:
        return np.stack([self(q) for q in np.asarray(qs, np.float64).reshape(-1, ACTION_DIM)])


class GripperKinematics(GripperFK):
    """Forward kinematics with orientations, and inverse kinematics along a sequence of gripper poses: what the
    policy's gripper-frame actions (``models.policy.action_frame``, frame "ee") are written and executed with.

        kin = GripperKinematics()
        pos, rot = kin.poses(q)                 # (14,) → (2, 3) world [m], (2, 3, 3)
        pos, rot = kin.batch_poses(qs)          # (N, 14) → (N, 2, 3), (N, 2, 3, 3)
        joints = kin.follow(q, pos_k, rot_k)    # from joints q (14,) through k poses → (k, 2, 6) arm joints [rad]

    ``follow`` solves each pose with the scripted experts' IK (``sim.ik.BimanualIK``, same settings and neutral
    posture), starting from the previous pose's solution, so a chunk of gripper poses becomes the joint targets an
    expert would have commanded for them.
    """

    def __init__(self, config: SceneConfig | None = None, ik: IKConfig | None = None):
        super().__init__(config)
        from sim.env import NEUTRAL_ARM  # env imports the tasks; keep the import local (as the experts do)

        self.ik = BimanualIK(self.state.model, ik, neutral=NEUTRAL_ARM)

    def poses(self, q) -> tuple[np.ndarray, np.ndarray]:
        self._set(q)
        st = self.state
        return (np.stack([st.gripper_pos(a) for a in ARMS]), np.stack([st.gripper_mat(a) for a in ARMS]))

    def batch_poses(self, qs) -> tuple[np.ndarray, np.ndarray]:
        qs = np.asarray(qs, np.float64).reshape(-1, ACTION_DIM)
        out = [self.poses(q) for q in qs]
        return (np.stack([p for p, _ in out]).reshape(len(qs), 2, 3),
                np.stack([r for _, r in out]).reshape(len(qs), 2, 3, 3))

    def follow(self, q, positions, rotations) -> np.ndarray:
        positions, rotations = np.asarray(positions, np.float64), np.asarray(rotations, np.float64)
        if positions.shape[1:] != (2, 3) or rotations.shape != positions.shape[:1] + (2, 3, 3):
            raise ValueError(f"expected (k, 2, 3) positions and (k, 2, 3, 3) rotations, got {positions.shape} "
                             f"and {rotations.shape}")
        self._set(q)
        out = np.empty((len(positions), 2, 6))
        for t in range(len(positions)):
            res = self.ik.solve(self.state.data.qpos, {a: (positions[t, i], rotations[t, i])
                                                       for i, a in enumerate(ARMS)})
            for i, a in enumerate(ARMS):
                out[t, i] = res.joints[a]
                self.state.set_arm_qpos(a, res.joints[a])
        return out


__all__ = ["GripperFK", "GripperKinematics"]

"""Read-only queries on the MuJoCo state that tasks, predicates and experts share (ids resolved once)."""

from __future__ import annotations

import mujoco
import numpy as np

from sim.constants import ARM_JOINTS, ARMS, GRIPPER_CTRL_RANGE, ROBOT_BASE_ORIGIN, gripper_site, joint_name


class SceneState:
    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData):
        self.model, self.data = model, data
        self._site = {a: model.site(gripper_site(a)).id for a in ARMS}
        self._arm_qadr = {
            a: np.array([model.jnt_qposadr[model.joint(joint_name(a, j)).id] for j in ARM_JOINTS]) for a in ARMS
        }
        self._finger_qadr = {a: model.jnt_qposadr[model.joint(f"{a}/left_finger").id] for a in ARMS}
        self._finger_geoms = {
            a: {
                side: {g for g in range(model.ngeom) if model.geom_bodyid[g] == model.body(f"{a}/{side}_finger_link").id}
                for side in ("left", "right")
            }
            for a in ARMS
        }
        self._body_geoms: dict[str, set[int]] = {}

    # --- robot -------------------------------------------------------------------------------------------------
    def gripper_pos(self, arm: str) -> np.ndarray:
        """Gripper site position [m], world frame."""
        return self.data.site_xpos[self._site[arm]].copy()

    def gripper_mat(self, arm: str) -> np.ndarray:
        return self.data.site_xmat[self._site[arm]].reshape(3, 3).copy()

    def arm_qpos(self, arm: str) -> np.ndarray:
        return self.data.qpos[self._arm_qadr[arm]].copy()

    def set_arm_qpos(self, arm: str, q) -> None:
        """Write the arm's 6 joint angles into qpos (positions only; call mj_kinematics or mj_forward after)."""
        self.data.qpos[self._arm_qadr[arm]] = q

    def finger_pos(self, arm: str) -> float:
        """Finger slide position [m] (0 = closed, ~0.037 = open)."""
        return float(self.data.qpos[self._finger_qadr[arm]])

    def gripper_opening(self, arm: str) -> float:
        lo, hi = GRIPPER_CTRL_RANGE
        return float(np.clip((self.finger_pos(arm) - lo) / (hi - lo), 0.0, 1.0))

    def proprio(self) -> np.ndarray:
        """14-dim state: per arm 6 joint angles [rad] + gripper opening 0..1."""
        parts = []
        for a in ARMS:
            parts += [self.arm_qpos(a), [self.gripper_opening(a)]]
        return np.concatenate(parts).astype(np.float32)

    def gripper_positions_base(self) -> np.ndarray:
        """(2, 3) gripper positions [m] in the robot base frame (left, right)."""
        return np.stack([self.gripper_pos(a) - np.asarray(ROBOT_BASE_ORIGIN) for a in ARMS]).astype(np.float32)

    # --- objects -----------------------------------------------------------------------------------------------
    def body_pos(self, name: str) -> np.ndarray:
        return self.data.xpos[self.model.body(name).id].copy()

    def body_quat(self, name: str) -> np.ndarray:
        return self.data.xquat[self.model.body(name).id].copy()

    def body_yaw(self, name: str) -> float:
        m = self.data.xmat[self.model.body(name).id].reshape(3, 3)
        return float(np.arctan2(m[1, 0], m[0, 0]))

    def body_up(self, name: str) -> np.ndarray:
        """The body's local z axis in world frame (tilt check)."""
        return self.data.xmat[self.model.body(name).id].reshape(3, 3)[:, 2].copy()

    def body_speed(self, name: str) -> float:
        b = self.model.body(name).id
        return float(np.linalg.norm(self.data.cvel[b][3:]))

    def joint_qpos(self, name: str) -> float:
        return float(self.data.qpos[self.model.jnt_qposadr[self.model.joint(name).id]])

    def geoms_of(self, body: str) -> set[int]:
        if body not in self._body_geoms:
            b = self.model.body(body).id
            self._body_geoms[body] = {g for g in range(self.model.ngeom) if self.model.geom_bodyid[g] == b}
        return self._body_geoms[body]

    def touching(self, arm: str, body: str) -> dict[str, bool]:
        """Which fingers of ``arm`` are in contact with ``body``."""
        target = self.geoms_of(body)
        hit = {"left": False, "right": False}
        for i in range(self.data.ncon):
            c = self.data.contact[i]
            pair = (int(c.geom1), int(c.geom2))
            for side, fg in self._finger_geoms[arm].items():
                if (pair[0] in fg and pair[1] in target) or (pair[1] in fg and pair[0] in target):
                    hit[side] = True
        return hit

    def grasped(self, arm: str, body: str) -> bool:
        """Both fingers of ``arm`` touch ``body`` and the gripper is not wide open."""
        t = self.touching(arm, body)
        return t["left"] and t["right"] and self.gripper_opening(arm) < 0.9

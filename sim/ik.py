"""Bimanual differential IK with mink: gripper-site pose targets → 6 joint targets per arm.

One QP for both arms: a FrameTask per gripper site, a light posture task towards the neutral pose, joint limits
(ConfigurationLimit). Non-arm dofs (objects, drawer, fingers) have no task on them and stay put.
"""

from __future__ import annotations

import copy
import weakref
from dataclasses import astuple, dataclass

import mink
import mujoco
import numpy as np

from sim.constants import ARM_JOINTS, ARMS, gripper_site, joint_name

# Top-down gripper orientation at yaw 0: site x axis (approach) points down, y axis (finger closing) along world +y.
_TOP_DOWN = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])


def top_down_rotation(yaw: float) -> np.ndarray:
    """Rotation of a gripper pointing straight down with its closing axis at ``yaw`` [rad] about world z."""
    c, s = np.cos(yaw), np.sin(yaw)
    rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return rz @ _TOP_DOWN


@dataclass
class IKConfig:
    """Args:
    position_cost / orientation_cost: FrameTask weights [1/m], [1/rad].
    posture_cost: pull towards the neutral pose, resolves the redundant wrist roll.
    damping: Levenberg-Marquardt damping of the QP; keeps unreachable targets from exploding.
    iterations: QP solves per call (each integrates ``dt``).
    forearm_roll_limit: |forearm_roll| bound [rad] used by IK only.
    dt: integration step [s] of one iteration.
    """

    position_cost: float = 1.0
    orientation_cost: float = 0.3
    posture_cost: float = 1e-3
    damping: float = 1e-3
    iterations: int = 3
    dt: float = 0.1
    solver: str = "daqp"
    # Narrower than the hardware range: keeps IK out of the flipped-wrist branch (forearm rolled by ~pi).
    forearm_roll_limit: float = 1.3


@dataclass
class IKResult:
    joints: dict[str, np.ndarray]  # arm → (6,) joint targets [rad]
    position_error: dict[str, float]  # arm → remaining distance to the target [m] (large = unreachable, clamped)


class BimanualIK:
    def __init__(self, model: mujoco.MjModel, config: IKConfig | None = None, neutral: np.ndarray | None = None):
        self.config = config or IKConfig()
        model = copy.copy(model)  # our own copy: joint ranges narrowed below, the simulation's untouched
        for arm in ARMS:
            j = model.joint(joint_name(arm, "forearm_roll")).id
            model.jnt_range[j] = (-self.config.forearm_roll_limit, self.config.forearm_roll_limit)
        self.model = model
        self.configuration = mink.Configuration(model)
        self.tasks = {
            arm: mink.FrameTask(
                gripper_site(arm), "site", position_cost=self.config.position_cost,
                orientation_cost=self.config.orientation_cost, lm_damping=1.0,
            )
            for arm in ARMS
        }
        self.posture = mink.PostureTask(model, cost=self.config.posture_cost)
        self.limits = [mink.ConfigurationLimit(model)]
        self._qadr = {
            arm: np.array([model.jnt_qposadr[model.joint(joint_name(arm, j)).id] for j in ARM_JOINTS]) for arm in ARMS
        }
        q0 = model.qpos0.copy()
        if neutral is not None:
            for arm in ARMS:
                q0[self._qadr[arm]] = neutral
        self.posture.set_target(q0)

    def solve(self, qpos: np.ndarray, targets: dict[str, tuple[np.ndarray, np.ndarray]]) -> IKResult:
        """Solve for ``targets`` (arm → (position [m], rotation 3×3)) from the configuration ``qpos``.

        Arms without a target hold their current site pose.
        """
        cfg = self.configuration
        cfg.update(qpos.copy())
        for arm in ARMS:
            if arm in targets:
                pos, rot = targets[arm]
                T = mink.SE3.from_rotation_and_translation(mink.SO3.from_matrix(np.asarray(rot)), np.asarray(pos))
            else:
                T = cfg.get_transform_frame_to_world(gripper_site(arm), "site")
            self.tasks[arm].set_target(T)
        tasks = [*self.tasks.values(), self.posture]
        for _ in range(self.config.iterations):
            vel = mink.solve_ik(cfg, tasks, self.config.dt, self.config.solver, self.config.damping, limits=self.limits)
            cfg.integrate_inplace(vel, self.config.dt)
        q = cfg.q
        joints = {arm: q[self._qadr[arm]].copy() for arm in ARMS}
        err = {}
        for arm in ARMS:
            achieved = cfg.get_transform_frame_to_world(gripper_site(arm), "site").translation()
            goal = targets[arm][0] if arm in targets else achieved
            err[arm] = float(np.linalg.norm(np.asarray(goal) - achieved))
        return IKResult(joints, err)


_SHARED: "weakref.WeakKeyDictionary[mujoco.MjModel, dict]" = weakref.WeakKeyDictionary()


def shared_ik(model: mujoco.MjModel, config: IKConfig | None = None, neutral: np.ndarray | None = None) -> BimanualIK:
    """One ``BimanualIK`` per (model, settings, neutral posture), reused: ``solve`` starts from the qpos it is given
    and resets both targets, so successive users of one model (an expert per recorded episode) share it. Building
    one copies the model and sets up mink (~60 ms, ~10 % of an expert episode's simulation before it was shared)."""
    config = config or IKConfig()
    key = (astuple(config), None if neutral is None else np.asarray(neutral, np.float64).tobytes())
    per_model = _SHARED.setdefault(model, {})
    if key not in per_model:
        per_model[key] = BimanualIK(model, config, neutral=neutral)
    return per_model[key]

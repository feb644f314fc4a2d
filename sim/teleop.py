"""Teleoperation by Cartesian targets: per-arm gripper-site goals → bounded reference steps → IK → 14-dim action.

    ctl = TeleopController(env.model)
    ctl.reset(env.state)                                  # targets := where the grippers are now
    ctl.set_target("left", pos, rot=R)                    # or yaw=… (top-down), pos [m] world frame
    ctl.set_gripper("left", 0.0)                          # 0 closed .. 1 open
    obs, info = env.step(ctl.step(env.state))            # one 50 Hz control tick
    ctl.status["left"].clamped, ctl.status["left"].distance

Each tick every arm's *reference* pose moves a bounded step (``max_speed``, ``max_angular_speed``) from where it was
towards the operator's target, and one IK solve for both arms turns the two references into joint targets (joint
limits are IK constraints). A target the arm cannot reach is clamped: when IK ends farther than ``clamp_tolerance``
from the reference, the reference is pulled back to the pose IK did reach, so it never runs away from the arm; the
arm stops at the edge of its workspace and the status reports ``clamped`` and the distance left to the target. When
IK fails (a solver exception or a non-finite result) the last good joint targets are held. This is the scripted
experts' idea (``sim.experts.base``: bounded step + IK, re-synced to the measured pose) for targets set by a person.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import mink
import mujoco
import numpy as np

from sim.constants import ARM_JOINTS, ARMS, CONTROL_HZ, gripper_site, joint_name
from sim.ik import BimanualIK, IKConfig, top_down_rotation

log = logging.getLogger(__name__)


@dataclass
class TeleopConfig:
    """Args:
    max_speed: [m/s] of the reference position (a gizmo dragged 30 cm away is followed at this speed).
    max_angular_speed: [rad/s] of the reference orientation.
    clamp_tolerance: [m] IK ending farther than this from the reference pulls the reference back to what IK reached.
    clamp_ticks: that many ticks in a row of it flag the arm ``clamped`` (a single hard tick, e.g. a quick turn near
        the wrist singularity, is not reported).
    resync_distance: [m] a measured gripper this far from the reference (blocked or pushed by contact) re-syncs the
        reference and the IK seed to the measured pose; below it IK starts from the commanded joints (servo lag
        at full speed is ~4-6 cm, so this stays above it).
    control_hz: ticks per second the bounded steps are computed for [Hz].
    ik: IK settings: the experts' defaults but a lower orientation cost, so a sideways drag that keeps the
        orientation (near the wrist singularity of the neutral pose) is not held back; the orientation still
        converges once the arm stops.
    """

    max_speed: float = 0.4
    max_angular_speed: float = 2.5
    clamp_tolerance: float = 0.004
    clamp_ticks: int = 3
    resync_distance: float = 0.08
    control_hz: float = CONTROL_HZ
    ik: IKConfig = field(default_factory=lambda: IKConfig(orientation_cost=0.1))

    def __post_init__(self):
        for name in ("max_speed", "max_angular_speed", "clamp_tolerance", "clamp_ticks", "resync_distance",
                     "control_hz"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")


@dataclass(frozen=True)
class ArmStatus:
    """Args:
    clamped: the target is out of reach (or IK failed): the arm holds at the closest pose it can reach.
    distance: [m] from the gripper pose IK commands to the operator's target (0 when it is reached).
    ik_error: [m] from the commanded gripper pose to this tick's reference step.
    ik_failed: IK raised or returned non-finite joints this tick; the last good joint targets were sent.
    """

    clamped: bool = False
    distance: float = 0.0
    ik_error: float = 0.0
    ik_failed: bool = False


def step_towards(pos: np.ndarray, rot: np.ndarray, goal_pos: np.ndarray, goal_rot: np.ndarray, max_step: float,
                 max_angle: float) -> tuple[np.ndarray, np.ndarray]:
    """Move a pose at most ``max_step`` [m] and ``max_angle`` [rad] towards a goal pose."""
    delta = np.asarray(goal_pos, float) - pos
    n = float(np.linalg.norm(delta))
    pos = pos + (delta if n <= max_step else delta * (max_step / n))
    w = mink.SO3.from_matrix(rot).inverse().multiply(mink.SO3.from_matrix(np.asarray(goal_rot, float))).log()
    ang = float(np.linalg.norm(w))
    if ang > max_angle:
        w = w * (max_angle / ang)
    return pos, rot @ mink.SO3.exp(w).as_matrix()


def _orthonormal(rot) -> np.ndarray:
    """The rotation nearest to ``rot`` (3×3); raises ValueError for non-finite or degenerate input."""
    r = np.asarray(rot, float)
    if r.shape != (3, 3) or not np.all(np.isfinite(r)):
        raise ValueError(f"rotation must be a finite 3x3 matrix, got shape {r.shape}")
    u, s, vt = np.linalg.svd(r)
    if s.min() < 1e-6:
        raise ValueError("rotation matrix is degenerate")
    r = u @ vt
    if np.linalg.det(r) < 0:
        raise ValueError("rotation matrix is a reflection (det < 0)")
    return r


class TeleopController:
    """Args:
    model: the env's MjModel (read only; IK keeps its own copy).
    config: speeds and tolerances (``TeleopConfig``).
    """

    def __init__(self, model: mujoco.MjModel, config: TeleopConfig | None = None):
        from sim.env import NEUTRAL_ARM  # env imports tasks; keep the import local (as the experts do)

        self.config = config or TeleopConfig()
        self.ik = BimanualIK(model, self.config.ik, neutral=NEUTRAL_ARM)
        self._neutral = NEUTRAL_ARM
        self.targets: dict[str, tuple[np.ndarray, np.ndarray]] = {}  # arm → operator's (pos, rot), world frame
        self.grip: dict[str, float] = {a: 1.0 for a in ARMS}
        self.status: dict[str, ArmStatus] = {a: ArmStatus() for a in ARMS}
        self._ref: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        self._last_q: dict[str, np.ndarray] = {a: NEUTRAL_ARM.copy() for a in ARMS}
        self._short: dict[str, int] = {a: 0 for a in ARMS}  # consecutive ticks IK fell short of the reference
        self._qadr = {a: np.array([model.jnt_qposadr[model.joint(joint_name(a, j)).id] for j in ARM_JOINTS])
                      for a in ARMS}

    # --- operator input ------------------------------------------------------------------------------------------
    def reset(self, state) -> None:
        """Targets and references := the grippers' current poses; joint targets := current joints; grip := opening."""
        for arm in ARMS:
            pose = (state.gripper_pos(arm), state.gripper_mat(arm))
            self.targets[arm] = (pose[0].copy(), pose[1].copy())
            self._ref[arm] = pose
            self._last_q[arm] = state.arm_qpos(arm)
            self.grip[arm] = state.gripper_opening(arm)
            self.status[arm] = ArmStatus()
            self._short[arm] = 0

    def set_target(self, arm: str, pos, rot=None, yaw: float | None = None) -> None:
        """Gripper-site target of ``arm``: ``pos`` [m] world frame; ``rot`` 3×3, or a top-down ``yaw`` [rad], or
        neither (keep the current target orientation). Raises ValueError on unknown arms or non-finite values."""
        self._check_arm(arm)
        p = np.asarray(pos, float)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"target position must be 3 finite numbers, got {pos!r}")
        if rot is not None and yaw is not None:
            raise ValueError("give rot or yaw, not both")
        if rot is not None:
            r = _orthonormal(rot)
        elif yaw is not None:
            if not np.isfinite(yaw):
                raise ValueError(f"yaw must be finite, got {yaw!r}")
            r = top_down_rotation(float(yaw))
        else:
            r = self.targets[arm][1] if arm in self.targets else top_down_rotation(0.0)
        self.targets[arm] = (p, r)

    def set_gripper(self, arm: str, opening: float) -> None:
        """Gripper command of ``arm``: 0 (closed) .. 1 (open); clipped."""
        self._check_arm(arm)
        if not np.isfinite(opening):
            raise ValueError(f"gripper opening must be finite, got {opening!r}")
        self.grip[arm] = float(np.clip(opening, 0.0, 1.0))

    @staticmethod
    def _check_arm(arm: str) -> None:
        if arm not in ARMS:
            raise ValueError(f"unknown arm {arm!r}; expected one of {ARMS}")

    # --- one control tick ----------------------------------------------------------------------------------------
    def step(self, state) -> np.ndarray:
        """The 14-dim action (per arm 6 joint targets [rad] + gripper 0..1) for this tick; updates ``status``."""
        if not self.targets:
            self.reset(state)
        cfg = self.config
        dt = 1.0 / cfg.control_hz
        refs = {}
        q = state.data.qpos.copy()
        for arm in ARMS:
            ref = self._ref.get(arm)
            if ref is None or np.linalg.norm(ref[0] - state.gripper_pos(arm)) > cfg.resync_distance:
                ref = (state.gripper_pos(arm), state.gripper_mat(arm))  # re-sync: solve from the measured joints
            else:
                q[self._qadr[arm]] = self._last_q[arm]  # solve from the commanded joints: one small step per tick
            refs[arm] = step_towards(*ref, *self.targets[arm], cfg.max_speed * dt, cfg.max_angular_speed * dt)
        failed, joints, achieved = self._solve(q, refs)
        action = []
        for arm in ARMS:
            goal = self.targets[arm][0]
            if failed:
                # Hold the last good joints; the reference restarts from the measured pose next tick.
                self._ref.pop(arm, None)
                self.status[arm] = ArmStatus(True, float(np.linalg.norm(goal - state.gripper_pos(arm))), 0.0, True)
            else:
                ik_err = float(np.linalg.norm(achieved[arm][0] - refs[arm][0]))
                short = ik_err > cfg.clamp_tolerance
                self._short[arm] = self._short[arm] + 1 if short else 0
                # IK fell short: the reference falls back to what IK reached, so it never runs ahead of the arm.
                self._ref[arm] = achieved[arm] if short else refs[arm]
                self._last_q[arm] = joints[arm]
                self.status[arm] = ArmStatus(self._short[arm] >= cfg.clamp_ticks,
                                             float(np.linalg.norm(goal - achieved[arm][0])), ik_err)
            action += [self._last_q[arm], [self.grip[arm]]]
        return np.concatenate(action)

    def _solve(self, qpos, refs):
        """IK for both references from ``qpos`` → (failed, joints, achieved site poses)."""
        try:
            res = self.ik.solve(qpos, refs)
            joints = res.joints
            if not all(np.all(np.isfinite(q)) for q in joints.values()):
                raise FloatingPointError("IK returned non-finite joints")
        except Exception as e:  # mink.NoSolutionFound, a degenerate QP, NaN: keep the last good solution
            log.warning("teleop IK failed (%s: %s); holding the last joint targets", type(e).__name__, e)
            return True, None, None
        cfg = self.ik.configuration  # holds the solved configuration
        achieved = {}
        for arm in ARMS:
            T = cfg.get_transform_frame_to_world(gripper_site(arm), "site")
            achieved[arm] = (T.translation().copy(), T.rotation().as_matrix().copy())
        return False, joints, achieved


__all__ = ["ArmStatus", "TeleopConfig", "TeleopController", "step_towards"]

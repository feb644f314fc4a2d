"""Closed-loop scripted experts.

An expert holds one *skill* per subtask. A skill is a list of phases; each control step the current phase turns the
*current* state (object poses, gripper poses) into a goal per arm, the arm moves a bounded Cartesian step from where
it is now towards that goal, and mink IK turns the step into joint targets. Because every step re-plans from the
measured state, noise injected into the executed actions (DART-style) is corrected, and the recorded label is the
expert's corrective action, not the noisy one. Phases can fall back (a grasp that slipped is re-attempted).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import mink
import numpy as np

from sim.constants import ARM_JOINTS, ARM_OFFSET, ARMS, CONTROL_HZ
from sim.ik import IKConfig, shared_ik, top_down_rotation
from sim.state import SceneState

StatePredicate = Callable[[SceneState], bool]


@dataclass
class ArmGoal:
    pos: np.ndarray  # gripper-site target, world frame [m]
    yaw: float  # closing-axis yaw of a top-down gripper [rad]
    grip: float  # gripper opening command 0 (closed) .. 1 (open)
    tol: float = 0.008  # reach tolerance [m]
    speed: float = 0.35  # max Cartesian speed [m/s]


@dataclass
class Phase:
    """One stage of a skill.

    Args:
        name: shown in logs.
        goals: state → goal per arm (arms not listed hold their pose and gripper).
        min_steps: stay at least this many control steps (e.g. while fingers close).
        until: extra completion condition besides "all goals reached".
        requires: must hold while in this phase, else fall back to ``fallback`` (e.g. object still grasped).
        done_if: the phase is already accomplished in this state and is skipped on (re)entry.
        max_steps: give up waiting and move on (e.g. a goal blocked by contact).
        on_enter: called with the state each time the phase becomes current (e.g. to latch a hold pose).
    """

    name: str
    goals: Callable[[SceneState], dict[str, ArmGoal]]
    min_steps: int = 0
    until: StatePredicate | None = None
    requires: StatePredicate | None = None
    fallback: int = 0
    done_if: StatePredicate | None = None
    max_steps: int = 150
    on_enter: Callable[[SceneState], None] | None = None


class Skill:
    """A phase machine for one subtask."""

    def __init__(self, phases: list[Phase]):
        self.phases = phases
        self.index = 0
        self.steps_in_phase = 0

    def start(self, state: SceneState, at: int = 0) -> None:
        index = at
        while index < len(self.phases) - 1 and self._skippable(state, index):
            index += 1
        self._enter(state, index)

    def _enter(self, state: SceneState, index: int) -> None:
        self.index = index
        self.steps_in_phase = 0
        if self.phases[index].on_enter is not None:
            self.phases[index].on_enter(state)

    def _skippable(self, state, index: int) -> bool:
        p = self.phases[index]
        return p.done_if is not None and p.done_if(state)

    @property
    def phase(self) -> Phase:
        return self.phases[self.index]

    def goals(self, state: SceneState) -> dict[str, ArmGoal]:
        p = self.phase
        if p.requires is not None and not p.requires(state):
            self.start(state, p.fallback)
            p = self.phase
        goals = p.goals(state)
        self.steps_in_phase += 1
        reached = all(np.linalg.norm(state.gripper_pos(a) - g.pos) < g.tol for a, g in goals.items())
        if self.index < len(self.phases) - 1 and self.steps_in_phase >= p.min_steps:
            if (reached and (p.until is None or p.until(state))) or self.steps_in_phase >= p.max_steps:
                self._enter(state, self.index + 1)
        return goals


@dataclass
class ExpertConfig:
    """Args:
    max_angular_speed / resync_distance: limits of the reference pose each arm follows.
    ik: IK settings.
    """

    max_angular_speed: float = 2.0  # [rad/s] of the reference orientation
    resync_distance: float = 0.04  # [m] reference-to-measured gap that re-syncs the reference
    ik: IKConfig = field(default_factory=IKConfig)


class ScriptedExpert:
    """Drives an ``AlohaEnv``: ``act()`` returns the expert's 14-dim action for the current state."""

    def __init__(self, env, skills: list[Skill], config: ExpertConfig | None = None):
        from sim.env import NEUTRAL_ARM  # env imports tasks; keep the import local to avoid a cycle

        self.env = env
        self.config = config or ExpertConfig()
        self.skills = skills
        self.ik = shared_ik(env.model, self.config.ik, neutral=NEUTRAL_ARM)
        self._active = -1
        self._ref: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        self.held_grip = {a: 1.0 for a in ARMS}
        self._last_q = {a: NEUTRAL_ARM.copy() for a in ARMS}  # last joint label per arm (held when idle)
        self.boundaries: list[tuple[int, int]] = []  # (control step, subtask index) when each subtask began
        self.last_targets: dict[str, tuple[np.ndarray, np.ndarray, float]] = {}  # what the last act() aimed at

    @property
    def subtask_index(self) -> int:
        return self.env.progress.index

    @property
    def phase_name(self) -> str:
        """The phase of the skill the last ``act()`` ran ("done" past the last, "" before the first)."""
        i = self._active
        if i < 0:
            return ""
        return self.skills[i].phase.name if i < len(self.skills) else "done"

    def act(self) -> np.ndarray:
        """The 14-dim joint-target action for the current state (one control step)."""
        targets = self.last_targets = self.targets()
        res = self.ik.solve(self.env.state.data.qpos, {a: (p, r) for a, (p, r, _) in targets.items()}) \
            if targets else None
        action = []
        for arm in ARMS:
            if arm in targets:
                self._last_q[arm] = res.joints[arm]
            action += [self._last_q[arm], [self.held_grip[arm]]]
        return np.concatenate(action)

    def retarget(self, action: np.ndarray, poses: dict[str, tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
        """``action`` with each arm in ``poses`` (arm → (site position [m], 3×3 rotation)) sent there instead, by IK
        from the current configuration: an execution fault for the expert to recover from (the recorded label
        stays ``action``)."""
        if not poses:
            return action
        res = self.ik.solve(self.env.state.data.qpos, poses)
        out = action.copy()
        for arm in poses:
            out[ARM_OFFSET[arm] : ARM_OFFSET[arm] + len(ARM_JOINTS)] = res.joints[arm]
        return out

    def targets(self) -> dict[str, tuple[np.ndarray, np.ndarray, float]]:
        """One control step of the expert as gripper targets: arm → (site position [m], 3×3 rotation, gripper
        opening 0..1) for the arms it commands now (the others hold). ``act`` turns them into joint targets by IK;
        an operator's gizmo takes them as they are (``backend.runtime.teleop.scripted``). Call one or the other
        once per step: both advance the expert."""
        state = self.env.state
        i = self.subtask_index
        if i != self._active:
            self._active = i
            self.boundaries.append((self.env.step_count, i))
            if i < len(self.skills):
                self.skills[i].start(state)
        goals = self.skills[i].goals(state) if i < len(self.skills) else {}
        dt = 1.0 / CONTROL_HZ
        out = {}
        for arm, g in goals.items():
            pos, rot = self._advance_reference(state, arm, g, dt)
            self.held_grip[arm] = g.grip
            out[arm] = (pos, rot, float(g.grip))
        return out

    def _advance_reference(self, state: SceneState, arm: str, g: ArmGoal, dt: float):
        """Move the arm's reference pose a bounded step towards the goal; re-sync it to the measured pose when
        the arm was pushed away from it (noise, contact), so the label always corrects from where the arm is."""
        measured_p, measured_r = state.gripper_pos(arm), state.gripper_mat(arm)
        ref = self._ref.get(arm)
        if ref is None or np.linalg.norm(ref[0] - measured_p) > self.config.resync_distance:
            ref = (measured_p, measured_r)
        p, r = ref
        delta = np.asarray(g.pos) - p
        n = np.linalg.norm(delta)
        step = g.speed * dt
        p = p + (delta if n <= step else delta * (step / n))
        goal_r = top_down_rotation(g.yaw)
        w = mink.SO3.from_matrix(r).inverse().multiply(mink.SO3.from_matrix(goal_r)).log()
        ang = np.linalg.norm(w)
        max_ang = self.config.max_angular_speed * dt
        if ang > max_ang:
            w = w * (max_ang / ang)
        r = r @ mink.SO3.exp(w).as_matrix()
        self._ref[arm] = (p, r)
        return p, r

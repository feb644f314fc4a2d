"""Run a scripted expert for one episode, with optional DART-style noise on the executed actions.

Besides Gaussian joint noise, a *grasp fault* can be injected: when the expert first starts to close its gripper,
the executed gripper is sent up to ``grasp_shift`` metres sideways (across its closing axis, either way) and closed
there, on the object's edge or beside it, as a learned policy's fingers do. The recorded labels stay the expert's,
whose phase machine reacts to what happened (the grasp holds, or it reopens, rises and grasps again), so the episode
records a recovery the clean expert never needs. A *hover fault* (``hover_shift``) holds the gripper off centre
when the expert first starts to descend onto the object, so it records steering back over it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from sim.constants import ARM_JOINTS, ARM_OFFSET, GRIPPER_DIM, GRIPPER_DIMS


@dataclass
class NoiseConfig:
    """Args:
    joint_std: std of Gaussian noise added to executed joint targets [rad] (labels stay clean).
    gripper_flip_prob: chance per step that the executed gripper command is perturbed by ±0.3.
    grasp_shift: [m] largest sideways offset of the executed gripper in the episode's first ``close`` phase (drawn
        from half of it to all of it; 0: none).
    grasp_shift_steps: control steps the fault lasts from there (see ``grasp_fault``).
    hover_shift: [m] largest offset of the executed gripper when the expert first starts to descend onto the
        object, in a random horizontal direction (``hover_fault``; 0: none).
    hover_shift_steps: control steps that fault lasts.
    """

    joint_std: float = 0.0
    gripper_flip_prob: float = 0.0
    grasp_shift: float = 0.0
    grasp_shift_steps: int = 30
    hover_shift: float = 0.0
    hover_shift_steps: int = 25

    def __post_init__(self):
        if min(self.joint_std, self.grasp_shift, self.hover_shift) < 0 or min(self.grasp_shift_steps,
                                                                               self.hover_shift_steps) < 1:
            raise ValueError("joint_std, grasp_shift and hover_shift must be >= 0 and their steps >= 1")


@dataclass
class EpisodeRecord:
    task: str
    seed: int
    instruction: str
    subtasks: list[dict]  # name, instruction, start, end (control steps, end exclusive)
    success: bool
    failure: str | None
    steps: int
    actions: np.ndarray  # (T, 14) expert labels
    executed: np.ndarray  # (T, 14) what was sent to the robot (label + noise)
    proprio: np.ndarray  # (T, 14) before each action
    gripper_pos: np.ndarray  # (T, 2, 3) before each action, robot base frame
    images: dict[str, list[np.ndarray]] = field(default_factory=dict)
    camera_every: int = 1  # images[k][t] was rendered at step t - t % camera_every (held in between)
    grasp_faults: int = 0  # control steps executed with the grasp fault's offset (NoiseConfig.grasp_shift)
    hover_faults: int = 0  # control steps executed with the hover fault's offset (NoiseConfig.hover_shift)

    def summary(self) -> dict:
        return {
            "task": self.task, "seed": self.seed, "instruction": self.instruction, "success": self.success,
            "failure": self.failure, "steps": self.steps, "subtasks": self.subtasks, "grasp_faults": self.grasp_faults,
            "hover_faults": self.hover_faults,
        }


def perturb(action: np.ndarray, noise: NoiseConfig, rng: np.random.Generator) -> np.ndarray:
    out = action.copy()
    if noise.joint_std > 0:
        for base in ARM_OFFSET.values():
            out[base : base + len(ARM_JOINTS)] += rng.normal(0.0, noise.joint_std, len(ARM_JOINTS))
    if noise.gripper_flip_prob > 0:
        for i in GRIPPER_DIMS:
            if rng.random() < noise.gripper_flip_prob:
                out[i] = float(np.clip(out[i] + rng.choice([-0.3, 0.3]), 0.0, 1.0))
    return out


def run_expert(
    env,
    seed: int,
    noise: NoiseConfig | None = None,
    record_images: bool = False,
    expert=None,
    on_step: Callable[[int, object, dict], None] | None = None,
    camera_every: int = 1,
) -> EpisodeRecord:
    """Reset ``env`` to ``seed`` and run its expert until success, failure or the time limit.

    ``camera_every`` > 1 records the cameras at 50 / camera_every Hz: steps 0, n, 2n, … get a fresh image (rendered
    from the state before that step's action, the observation's own images if ``env`` rendered them) and the steps
    in between repeat it, as a slower camera would, so every step still has its frame. With ``EnvConfig(render=False)``
    only those steps are rendered (rendering is most of an episode's time; the models read 10 Hz).
    """
    from sim.experts import make_expert

    if camera_every < 1:
        raise ValueError(f"camera_every must be >= 1, got {camera_every}")
    noise = noise or NoiseConfig()
    obs = env.reset(seed)
    expert = expert or make_expert(env)
    rng = np.random.default_rng(seed + 1_000_003)
    acts, execd, prop, grip = [], [], [], []
    images: dict[str, list] = {}
    frame: dict[str, np.ndarray] = {}
    info = env.info()
    hover, grasp = hover_fault(noise, rng), grasp_fault(noise, rng)
    for t in range(env.max_steps):
        a = expert.act()
        e = grasp.apply(expert, hover.apply(expert, perturb(a, noise, rng)))
        acts.append(a)
        execd.append(e)
        prop.append(obs.proprio)
        grip.append(obs.gripper_pos)
        if record_images:
            if t % camera_every == 0:
                frame = obs.images or env.render()
            for k, v in frame.items():
                images.setdefault(k, []).append(v)
        obs, info = env.step(e)
        if on_step is not None:
            on_step(t, obs, info)
        if info["terminated"]:
            break
    starts = [s for s, _ in expert.boundaries]
    subtasks = []
    for i, sub in enumerate(env.episode.subtasks):
        start = starts[i] if i < len(starts) else None
        end = starts[i + 1] if i + 1 < len(starts) else (env.step_count if start is not None else None)
        subtasks.append({"name": sub.name, "instruction": sub.instruction, "start": start, "end": end})
    return EpisodeRecord(
        task=env.task.name, seed=seed, instruction=env.instruction, subtasks=subtasks,
        success=bool(info["success"]), failure=info["failure"], steps=env.step_count,
        actions=np.asarray(acts), executed=np.asarray(execd), proprio=np.asarray(prop),
        gripper_pos=np.asarray(grip), images=images, camera_every=camera_every, grasp_faults=grasp.steps,
        hover_faults=hover.steps,
    )


class PhaseFault:
    """A sideways offset of the executed gripper that starts when the expert first enters phase ``phase``: the
    gripper it commands is held at that step's target moved ``size`` metres along ``direction(rotation)`` (ramped
    in over ``RAMP`` steps) for ``length`` steps, whatever the expert does meanwhile; the labels stay the expert's,
    which already react to where the gripper really is. ``finger_open_steps``: None leaves the fingers to the
    labels; N holds them open for N steps, then closed to the end."""

    RAMP = 8  # steps over which the offset grows to its full size

    def __init__(self, phase: str, size: float = 0.0, length: int = 0,
                 direction: Callable[[np.ndarray], np.ndarray] | None = None, finger_open_steps: int | None = None):
        self.phase, self.size, self.length = phase, size, length
        self.direction, self.finger_open_steps = direction, finger_open_steps
        self.poses: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}  # arm → (target, rotation, offset)
        self.steps = 0  # control steps executed with the fault so far

    def apply(self, expert, executed: np.ndarray) -> np.ndarray:
        if self.size == 0 or self.steps >= self.length:
            return executed
        if not self.poses:
            if expert.phase_name != self.phase:
                return executed
            for arm, (pos, rot, _) in expert.last_targets.items():
                self.poses[arm] = (np.array(pos), np.array(rot), self.size * self.direction(np.asarray(rot)))
        self.steps += 1
        ramp = min(1.0, self.steps / self.RAMP)
        out = expert.retarget(executed, {a: (p + ramp * d, r) for a, (p, r, d) in self.poses.items()})
        if self.finger_open_steps is not None:
            for arm in self.poses:
                out[GRIPPER_DIM[arm]] = 1.0 if self.steps <= self.finger_open_steps else 0.0
        return out


def grasp_fault(noise: NoiseConfig, rng: np.random.Generator) -> PhaseFault:
    """A failed grasp to recover from (see the module doc): at the first ``close`` the gripper moves
    ``grasp_shift`` × U(0.5, 1) metres sideways, perpendicular to the fingers' closing axis (``rotation[:, 1]``),
    either way, with the fingers held open for 12 steps while it gets there, then closes there (on the object's
    edge or beside it); the expert's labels reopen, rise and grasp again."""
    if noise.grasp_shift == 0:
        return PhaseFault("close")
    size = rng.uniform(0.5, 1.0) * noise.grasp_shift  # drawn only when faults are on: the noise stream stays
    sign = rng.choice([-1.0, 1.0])

    def across(rot):
        v = np.array([rot[0, 2], rot[1, 2], 0.0])  # horizontal, perpendicular to a top-down grip's closing axis
        return sign * v / max(np.linalg.norm(v), 1e-9)

    return PhaseFault("close", size, noise.grasp_shift_steps, across, finger_open_steps=12)


def hover_fault(noise: NoiseConfig, rng: np.random.Generator) -> PhaseFault:
    """An off-centre descent to correct: at the first ``descend`` the gripper is held ``hover_shift`` × U(0.5, 1)
    metres off in a random horizontal direction for ``hover_shift_steps``, fingers as labelled. The expert, which
    descends only once centred, holds its height and steers back over the object, so a grasp subtask's windows
    start away from where it ends: its goal is the object, not wherever the gripper happens to hover."""
    if noise.hover_shift == 0:
        return PhaseFault("descend")
    size = rng.uniform(0.5, 1.0) * noise.hover_shift
    angle = rng.uniform(0.0, 2 * np.pi)
    d = np.array([np.cos(angle), np.sin(angle), 0.0])
    return PhaseFault("descend", size, noise.hover_shift_steps, lambda rot: d)


__all__ = ["EpisodeRecord", "NoiseConfig", "PhaseFault", "grasp_fault", "hover_fault", "perturb", "run_expert"]

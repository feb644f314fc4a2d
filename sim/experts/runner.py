"""Run a scripted expert for one episode, with optional DART-style noise on the executed actions.

Besides Gaussian joint noise, a *grasp fault* can be injected: when the expert first starts to close its gripper,
the executed gripper is sent up to ``grasp_shift`` metres sideways (across its closing axis, either way) and closed
there, on the object's edge or beside it, as a learned policy's fingers do. The recorded labels stay the expert's,
whose phase machine reacts to what happened (the grasp holds, or it reopens, rises and grasps again), so the episode
records a recovery the clean expert never needs.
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
    grasp_shift_steps: control steps the fault lasts from there (see ``GraspFault``).
    """

    joint_std: float = 0.0
    gripper_flip_prob: float = 0.0
    grasp_shift: float = 0.0
    grasp_shift_steps: int = 30

    def __post_init__(self):
        if self.joint_std < 0 or self.grasp_shift < 0 or self.grasp_shift_steps < 1:
            raise ValueError("joint_std and grasp_shift must be >= 0 and grasp_shift_steps >= 1")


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

    def summary(self) -> dict:
        return {
            "task": self.task, "seed": self.seed, "instruction": self.instruction, "success": self.success,
            "failure": self.failure, "steps": self.steps, "subtasks": self.subtasks, "grasp_faults": self.grasp_faults,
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
    fault = GraspFault(noise, rng)
    for t in range(env.max_steps):
        a = expert.act()
        e = fault.apply(expert, perturb(a, noise, rng))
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
        gripper_pos=np.asarray(grip), images=images, camera_every=camera_every, grasp_faults=fault.steps,
    )


class GraspFault:
    """A failed grasp to recover from (see the module doc). When the expert first enters ``close``, the gripper
    it commands is held at that target moved sideways across its closing axis: fingers open for ``OPEN`` steps while
    it gets there, then closed for the rest of ``grasp_shift_steps``, whatever the expert does meanwhile (its labels
    already react: a gripper that closed beside the object reopens and rises)."""

    RAMP = 8  # steps over which the offset grows to its full size
    OPEN = 12  # steps the fingers are held open before they are closed

    def __init__(self, noise: NoiseConfig, rng: np.random.Generator):
        self.length = noise.grasp_shift_steps
        # drawn only when faults are on, so a run without them keeps its noise stream
        self.size = rng.uniform(0.5, 1.0) * noise.grasp_shift if noise.grasp_shift > 0 else 0.0
        self.sign = rng.choice([-1.0, 1.0]) if noise.grasp_shift > 0 else 1.0
        self.poses: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}  # arm → (target, rotation, offset)
        self.steps = 0  # control steps executed with the fault so far

    def apply(self, expert, executed: np.ndarray) -> np.ndarray:
        if self.size == 0 or self.steps >= self.length:
            return executed
        if not self.poses:
            if expert.phase_name != "close":
                return executed
            for arm, (pos, rot, _) in expert.last_targets.items():
                axis = rot[:, 2]  # the fingers' closing axis (see skills.current_yaw)
                across = np.array([axis[0], axis[1], 0.0]) / max(np.linalg.norm(axis[:2]), 1e-9)
                self.poses[arm] = (np.array(pos), np.array(rot), self.sign * self.size * across)
        self.steps += 1
        ramp = min(1.0, self.steps / self.RAMP)
        out = expert.retarget(executed, {a: (p + ramp * d, r) for a, (p, r, d) in self.poses.items()})
        for arm in self.poses:
            out[GRIPPER_DIM[arm]] = 1.0 if self.steps <= self.OPEN else 0.0
        return out

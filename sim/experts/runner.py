"""Run a scripted expert for one episode, with optional DART-style noise on the executed actions."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from sim.constants import ARM_JOINTS, ARM_OFFSET, GRIPPER_DIMS


@dataclass
class NoiseConfig:
    """Args:
    joint_std: std of Gaussian noise added to executed joint targets [rad] (labels stay clean).
    gripper_flip_prob: chance per step that the executed gripper command is perturbed by ±0.3.
    """

    joint_std: float = 0.0
    gripper_flip_prob: float = 0.0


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

    def summary(self) -> dict:
        return {
            "task": self.task, "seed": self.seed, "instruction": self.instruction, "success": self.success,
            "failure": self.failure, "steps": self.steps, "subtasks": self.subtasks,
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
    for t in range(env.max_steps):
        a = expert.act()
        e = perturb(a, noise, rng)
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
        gripper_pos=np.asarray(grip), images=images, camera_every=camera_every,
    )


__all__ = ["EpisodeRecord", "NoiseConfig", "perturb", "run_expert"]

"""What the policy and the retriever may see of the robot: camera images, proprioception, the action it was last
sent and instructions.

    obs = policy_observation(env_obs, instruction, subtask_instruction)
    set(obs) == POLICY_OBSERVATION_KEYS         # images, proprio, last_action, instruction, subtask_instruction

Never object poses, gripper positions from the simulator, contacts or any other simulator state: the env's
``Observation.objects`` and ``gripper_pos`` are not copied. The instructions come from the operator (the global one)
and from the subtask tracker (the current subtask).
"""

from __future__ import annotations

import numpy as np

from models.policy.observation_keys import OBS_IMAGES, OBS_INSTRUCTION, OBS_LAST_ACTION, OBS_PROPRIO, OBS_SUBTASK

POLICY_OBSERVATION_KEYS = frozenset({OBS_IMAGES, OBS_PROPRIO, OBS_LAST_ACTION, OBS_INSTRUCTION, OBS_SUBTASK})


def policy_observation(env_obs, instruction: str, subtask_instruction: str, require_images: bool = True,
                       last_action=None) -> dict:
    """The policy's observation from an ``sim.Observation`` (images and proprio copied; nothing else read).
    ``require_images=False``: a step between camera frames (``RolloutConfig.frame_every``) gives ``images == {}``.
    ``last_action``: the (14,) action the caller last sent the robot (None before the first)."""
    images = {k: np.array(v, copy=True) for k, v in env_obs.images.items()}
    if not images and require_images:
        raise ValueError("the env renders no camera images (EnvConfig(render=False)?): a policy needs its cameras")
    return {
        OBS_IMAGES: images,
        OBS_PROPRIO: np.array(env_obs.proprio, np.float32, copy=True),
        OBS_LAST_ACTION: None if last_action is None else np.array(last_action, np.float64, copy=True),
        OBS_INSTRUCTION: str(instruction),
        OBS_SUBTASK: str(subtask_instruction),
    }


__all__ = ["POLICY_OBSERVATION_KEYS", "policy_observation"]

"""The keys of a policy's observation, spelled once (a leaf without torch: the runtime and the UI import it)."""

OBS_IMAGES, OBS_PROPRIO, OBS_INSTRUCTION, OBS_SUBTASK = "images", "proprio", "instruction", "subtask_instruction"
# the (14,) action the robot was last sent (None/absent before the first one): what a real controller knows
OBS_LAST_ACTION = "last_action"

__all__ = ["OBS_IMAGES", "OBS_INSTRUCTION", "OBS_LAST_ACTION", "OBS_PROPRIO", "OBS_SUBTASK"]

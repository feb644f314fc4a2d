"""The keys of a policy's observation, spelled once (a leaf without torch: the runtime and the UI import it)."""

OBS_IMAGES, OBS_PROPRIO, OBS_INSTRUCTION, OBS_SUBTASK = "images", "proprio", "instruction", "subtask_instruction"

__all__ = ["OBS_IMAGES", "OBS_INSTRUCTION", "OBS_PROPRIO", "OBS_SUBTASK"]

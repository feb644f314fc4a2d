"""The names of the frames a chunk is written or carried over in — a leaf without imports, so that the CLI can
list them without loading numpy, scipy or OpenCV.

``ACTION_FRAMES``: what a policy writes its chunk in (``models.policy.action_frame``). ``REPLAY_FRAMES``: how
nearest-neighbour replay carries a neighbour's chunk over to the query (``models.policy.nn_replay``): the action
frames, plus "goal" (warped to an estimated subtask goal, ``goal_warp``) and "in-hand".
"""

ACTION_FRAMES = ("absolute", "relative", "ee")
REPLAY_FRAMES = ACTION_FRAMES + ("goal", "in-hand")
GOAL_KINDS = ("subtask", "keyframe")

__all__ = ["ACTION_FRAMES", "GOAL_KINDS", "REPLAY_FRAMES"]

"""Which frame the policy writes its action chunks in: absolute joint targets, or arm joints relative to the proprio.

    frame = "relative"
    model_actions = to_model(actions, origin, frame)     # (k, 14): arm joints - origin's arm joints; grippers as is
    actions = to_robot(model_actions, origin, frame)     # back to absolute joint targets
    stats = fit_frame_stats(library_stats, chunks, proprio, frame)   # the bins' bounds in the model's frame

Why relative (measured, results/policy_eval.md): with absolute targets binned over the whole joint range
(256 levels over ~2.5 rad ≈ 0.01 rad a level) one 0.1 s step of the expert moves ~1–3 levels, so a token-level
loss barely separates "move" from "stay" and the learned chunks moved only ~80 % of the expert's distance; the
approach lagged and 43/50 rollouts never reached the cube. Written relative to the window's proprio, the bins span
the range of chunk *motions* (a few tenths of a radian), ~20× finer, and a retrieved demo's chunk says how its arm
moved rather than where another scene's cube was, so it transfers. Grippers stay absolute: their command (0..1) is
not in the proprio's units and open/closed is a state, not a motion.
"""

from __future__ import annotations

import numpy as np

from models.normalization import Bounds, NormStats
from sim.constants import GRIPPER_DIMS, JOINT_DIMS

ACTION_FRAMES = ("absolute", "relative")
_JOINTS = list(JOINT_DIMS)


def check_frame(frame: str) -> str:
    if frame not in ACTION_FRAMES:
        raise ValueError(f"action_frame must be one of {ACTION_FRAMES}, got {frame!r}")
    return frame


def to_model(actions, origin, frame: str) -> np.ndarray:
    """(..., k, 14) absolute chunk(s) → the model's frame; ``origin`` (..., 14) is the proprio at the window start."""
    a = np.array(actions, np.float64)
    if check_frame(frame) == "relative":
        o = np.asarray(origin, np.float64)
        a[..., _JOINTS] -= o[..., None, _JOINTS]
    return a


def to_robot(actions, origin, frame: str) -> np.ndarray:
    """Inverse of ``to_model``: the model's chunk(s) → absolute joint targets (float32)."""
    a = np.array(actions, np.float64)
    if check_frame(frame) == "relative":
        o = np.asarray(origin, np.float64)
        a[..., _JOINTS] += o[..., None, _JOINTS]
    return a.astype(np.float32)


def rest_action(proprio) -> np.ndarray:
    """The command of a robot that has not been sent anything yet: hold the measured arm joints, grippers open
    (what the env's reset commands, ``AlohaEnv.neutral_action``); a window at frame 0 reads it as its last action."""
    a = np.array(proprio, np.float64)
    a[list(GRIPPER_DIMS)] = 1.0
    return a


def fit_frame_stats(stats: NormStats, chunks, proprio, frame: str, margin: float = 0.05) -> NormStats:
    """The bounds the codec bins the model's actions with. Absolute: ``stats`` as they are. Relative: arm-joint
    bounds of ``chunks - proprio`` over the training windows (``chunks`` (N, k, 14), ``proprio`` (N, 14)), widened
    by ``margin`` × their width; gripper bounds and the proprio bounds are kept."""
    if check_frame(frame) == "absolute":
        return stats
    rel = to_model(chunks, proprio, frame).reshape(-1, stats.action.dims)
    if not len(rel):
        raise ValueError("fit_frame_stats needs at least one training window")
    low, high = stats.action.low.copy(), stats.action.high.copy()
    lo, hi = rel[:, _JOINTS].min(0), rel[:, _JOINTS].max(0)
    pad = margin * np.maximum(hi - lo, 1e-6)
    low[_JOINTS], high[_JOINTS] = lo - pad, hi + pad
    meta = dict(stats.meta) | {"action_frame": frame, "relative_fit_windows": int(len(chunks))}
    return NormStats(Bounds(low, high), stats.proprio, meta)


__all__ = ["ACTION_FRAMES", "check_frame", "fit_frame_stats", "rest_action", "to_model", "to_robot"]

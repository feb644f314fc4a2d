"""Which frame the policy writes its action chunks in: absolute joint targets, arm joints relative to the proprio,
or gripper poses relative to the measured gripper poses.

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

Why "ee" (gripper frame): per arm ``[dx, dy, dz, rx, ry, rz, grip]`` — the target gripper-site position minus the
measured one at the window start (world axes, metres) and the target orientation relative to the measured one
(rotation vector in the measured gripper's own axes, radians); the same 14 slots, grippers where they were. The
relative frame still asks the model to turn "the cube is 14 cm to the left" into six joint deltas, a map that
changes with the arm's configuration: measured, the relative-frame policies moved only 0.3–0.8 of the expert's
sideways displacement per chunk, even with the true goal handed to them (results/policy_experiments.md, steering).
In the gripper frame that displacement *is* the action. ``to_robot`` turns the poses back into joint targets with
the experts' own IK, chained from the window's proprio (``sim.kinematics.GripperKinematics.follow``): recorded
chunks come back to within 4 mm and 0.03 rad of their gripper poses (tests/test_action_frame_ee.py); the joints
themselves may split the wrist's redundant roll differently from the recording.
"""

from __future__ import annotations

import threading

import numpy as np
from scipy.spatial.transform import Rotation

from models.policy.frame_names import ACTION_FRAMES
from models.normalization import Bounds, NormStats
from sim.constants import ARM_OFFSET, ARMS, GRIPPER_DIMS, JOINT_DIMS

_JOINTS = list(JOINT_DIMS)
_KIN = None
_KIN_LOCK = threading.Lock()  # one kinematics model per process; its MjData is scratch space


def _kinematics():
    global _KIN
    if _KIN is None:
        from sim.kinematics import GripperKinematics

        _KIN = GripperKinematics()
    return _KIN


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
    elif frame == "ee":
        a = _ee_to_model(a, np.asarray(origin, np.float64))
    return a


def to_robot(actions, origin, frame: str) -> np.ndarray:
    """Inverse of ``to_model``: the model's chunk(s) → absolute joint targets (float32)."""
    a = np.array(actions, np.float64)
    if check_frame(frame) == "relative":
        o = np.asarray(origin, np.float64)
        a[..., _JOINTS] += o[..., None, _JOINTS]
    elif frame == "ee":
        o = np.asarray(origin, np.float64)
        if a.ndim == 2:
            a = _ee_to_robot(a, o)
        else:
            flat, origins = a.reshape(-1, *a.shape[-2:]), np.broadcast_to(o, a.shape[:-2] + o.shape[-1:])
            a = np.stack([_ee_to_robot(c, oo) for c, oo in zip(flat, origins.reshape(-1, o.shape[-1]))]
                         ).reshape(a.shape)
    return a.astype(np.float32)


def gripper_positions(proprio) -> np.ndarray:
    """(..., 14) joints → (..., 2, 3) both gripper sites in the robot base frame [m] (forward kinematics; the frame
    of the episodes' ``gripper_pos`` and of the windows' goals)."""
    q = np.asarray(proprio, np.float64)
    with _KIN_LOCK:
        out = _kinematics().batch(q.reshape(-1, q.shape[-1]))
    return out.reshape(q.shape[:-1] + (2, 3))


def _ee_to_model(a: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """(..., k, 14) joint targets, origin (..., 14) → (..., k, 14) gripper-frame actions (module docstring)."""
    lead, k = a.shape[:-2], a.shape[-2]
    with _KIN_LOCK:
        kin = _kinematics()
        p, r = kin.batch_poses(a.reshape(-1, a.shape[-1]))
        p0, r0 = kin.batch_poses(np.broadcast_to(origin, lead + origin.shape[-1:]).reshape(-1, origin.shape[-1]))
    p, r = p.reshape(-1, k, 2, 3), r.reshape(-1, k, 2, 3, 3)
    p0, r0 = p0.reshape(-1, 1, 2, 3), r0.reshape(-1, 1, 2, 3, 3)
    rel = np.swapaxes(r0, -1, -2) @ r  # target orientation in the measured gripper's axes
    rv = Rotation.from_matrix(rel.reshape(-1, 3, 3)).as_rotvec().reshape(p.shape)
    out = a.reshape(-1, k, a.shape[-1]).copy()
    for i, arm in enumerate(ARMS):
        off = ARM_OFFSET[arm]
        out[..., off:off + 3] = p[..., i, :] - p0[..., i, :]
        out[..., off + 3:off + 6] = rv[..., i, :]
    return out.reshape(a.shape)


def _ee_to_robot(a: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """One (k, 14) gripper-frame chunk → (k, 14) joint targets, by IK chained from the proprio ``origin``."""
    if a.ndim != 2 or origin.shape != a.shape[-1:]:
        raise ValueError(f"expected a (k, 14) chunk and a (14,) origin, got {a.shape} and {origin.shape}")
    with _KIN_LOCK:
        kin = _kinematics()
        p0, r0 = kin.poses(origin)
        pos, rot = np.empty((len(a), 2, 3)), np.empty((len(a), 2, 3, 3))
        for i, arm in enumerate(ARMS):
            off = ARM_OFFSET[arm]
            pos[:, i] = p0[i] + a[:, off:off + 3]
            rot[:, i] = r0[i] @ Rotation.from_rotvec(a[:, off + 3:off + 6]).as_matrix()
        joints = kin.follow(origin, pos, rot)
    out = a.copy()
    for i, arm in enumerate(ARMS):
        off = ARM_OFFSET[arm]
        out[:, off:off + 6] = joints[:, i]
    return out


def rest_action(proprio) -> np.ndarray:
    """The command of a robot that has not been sent anything yet: hold the measured arm joints, grippers open
    (what the env's reset commands, ``AlohaEnv.neutral_action``); a window at frame 0 reads it as its last action."""
    a = np.array(proprio, np.float64)
    a[list(GRIPPER_DIMS)] = 1.0
    return a


def fit_frame_stats(stats: NormStats, chunks, proprio, frame: str, margin: float = 0.05) -> NormStats:
    """The bounds the codec bins the model's actions with. Absolute: ``stats`` as they are. Relative (and "ee"):
    arm-joint (gripper-pose) bounds of the chunks in the model's frame over the training windows (``chunks`` (N, k, 14), ``proprio`` (N, 14)), widened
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


__all__ = ["check_frame", "fit_frame_stats", "gripper_positions", "rest_action", "to_model",
           "to_robot"]

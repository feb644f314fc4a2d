"""Carry a demo's chunk over to a scene whose goal is elsewhere: warp the demo's gripper path so that it ends where
the *query's* subtask ends instead of where the demo's did.

    goals = window_goals(pool)                                    # (N, 2, 3) each window's subtask-end grippers [m]
    actions = warp_chunk(chunk, demo_proprio, goals[i], proprio, goal)   # (k, 14) joint targets for the query

Why (results/residual/): replaying the nearest library window's joint targets solves SingleArmGrasp from a
600-episode library (41/50) and fails from a 60-episode one (8/50): the nearest of 60 scenes has its cube a few
centimetres from the query's, and a recorded path goes to *its* cube. The gripper frame ("ee", the demo's motion
from the demo's own gripper pose applied from the query's) moves the start, not the end. What differs between two
scenes of one subtask is mostly where the subtask ends — the cube, the bin, the lifted height — and that is what a
policy with goal tokens estimates from its cameras (``TextActionPolicy.estimate_goal``, the hindsight goal its
image tower was pretrained on).

The warp, per arm, in the robot base frame. Let ``d0`` be the demo's gripper at the window start, ``gd`` its
subtask end, ``p(t)`` the demo's chunk targets (forward kinematics of its joint targets); ``q0`` and ``gq`` the
query's. The demo's path from ``d0`` is applied from ``q0`` (the "ee" frame) and shifted by the share ``a(t)`` of
the demo's remaining way it has covered at ``t`` times what the demo's remaining way misses the query's by:

    q(t) = q0 + (p(t) - d0) + a(t) * ((gq - q0) - (gd - d0)),     a(t) = clip((p(t) - d0)·(gd - d0) / |gd - d0|², 0, 1)

so a chunk that reaches the demo's goal reaches the query's goal, and a chunk that has barely started moves as the
demo moved. When the demo is already within ``settle`` of its goal (a grasp closing in place, the end of a lift)
``a = 1``: the query holds the same offset from its own goal as the demo from its. The correction is capped at
``max_shift`` per arm (a goal estimate farther off than that is not trusted). Orientations follow the demo's
relative rotation and the grippers its commands, as in the "ee" frame; the joint targets come from the experts' IK.
"""

from __future__ import annotations

import numpy as np

from models.policy.action_frame import gripper_positions, to_model, to_robot
from models.policy.frame_names import GOAL_KINDS
from sim.constants import ARM_OFFSET, ARMS, GRIPPER_DIM


def _groups(ids, order=None) -> list[np.ndarray]:
    """The rows of each distinct value of ``ids`` (one pass, not a scan per value), each group in increasing
    ``order`` (None: row order)."""
    _, which = np.unique(np.asarray(ids), return_inverse=True)
    which = np.asarray(which).reshape(-1)
    rows = np.argsort(which, kind="stable") if order is None else np.lexsort((np.asarray(order), which))
    return np.split(rows, np.flatnonzero(np.diff(which[rows])) + 1)


def window_goals(pool, kind: str = "subtask") -> np.ndarray:
    """(N, 2, 3) [m] each pool window's goal for both grippers, from the pool alone (a library pool carries no goal
    column). ``kind`` "subtask": the positions at the end of the window's subtask — the gripper position of the
    first window of the episode's next subtask, or for its last subtask the position its last window's chunk ends
    at (a pool with a ``goal`` column, built from episodes, returns that). "keyframe": ``keyframe_goals``."""
    if kind not in GOAL_KINDS:
        raise ValueError(f"goal kind must be one of {GOAL_KINDS}, got {kind!r}")
    if kind == "keyframe":
        return keyframe_goals(pool, window_goals(pool, "subtask"))
    if getattr(pool, "goal", None) is not None and np.all(np.isfinite(pool.goal)):
        return np.asarray(pool.goal, np.float64)
    episodes = np.asarray(pool.episode_id)
    sub = np.asarray(pool.subtask_index)
    phase = np.asarray(pool.phase)
    start_pos = gripper_positions(np.asarray(pool.proprio, np.float64))  # (N, 2, 3)
    end_pos = gripper_positions(np.asarray(pool.actions[:, -1], np.float64))
    goals = np.full((len(sub), 2, 3), np.nan)
    for rows in _groups(episodes):
        subs = np.unique(sub[rows])
        for j, s in enumerate(subs):
            mine = rows[sub[rows] == s]
            if j + 1 < len(subs):
                nxt = rows[sub[rows] == subs[j + 1]]
                goals[mine] = start_pos[nxt[np.argmin(phase[nxt])]]
            else:
                goals[mine] = end_pos[mine[np.argmax(phase[mine])]]
    return goals


def keyframe_goals(pool, subtask_goals: np.ndarray, threshold: float = 0.5) -> np.ndarray:
    """(N, 2, 3) [m] per window and arm: where that arm's gripper is commanded when its gripper next changes state
    (a close or an open) within the window's subtask, else ``subtask_goals`` (the subtask's end).

    Why: one subtask of the bin and drawer tasks ("put the red cube in the red bin") is a reach, a grasp, a carry and
    a release, so its end is the bin, and a path warped only to the end still grasps at the demo's cube. The next
    gripper event is the subtask's next keyframe (the grasp, then the release; the "next best pose" of keyframe
    policies): before the grasp the goal is the query's cube, after it the query's bin. The events are read from
    the windows' own chunks (recorded commands; the grippers' 0..1 openings crossing ``threshold``), in time order
    within each episode's subtask (windows sorted by phase; a window's chunk overlaps the next windows', so the
    first change in the first chunk that has one is the earliest). The same function labels the goal localiser's
    training windows and the library's windows, so what is estimated and what is warped from mean the same."""

    out = np.array(subtask_goals, np.float64, copy=True)
    if not len(out):
        return out
    episode = np.unique(np.asarray(pool.episode_id), return_inverse=True)[1].reshape(-1)
    sub = np.asarray(pool.subtask_index).astype(np.int64)
    actions = pool.actions
    dims = [GRIPPER_DIM[arm] for arm in ARMS]
    events = []  # (window row, arm, chunk row, chunk step) for the FK pass
    for rows in _groups(episode * (sub.max() + 1) + sub, order=pool.phase):  # one episode's subtask, in time order
        grip = np.asarray(actions[rows][:, :, dims], np.float64) >= threshold  # (n, k, 2) open?
        n = len(rows)
        for a in range(len(ARMS)):
            g = grip[:, :, a]
            # first[s][i]: the first window >= i whose chunk holds a command of state s (n: none)
            first = {state: np.minimum.accumulate(np.where((g == state).any(1), np.arange(n), n)[::-1])[::-1]
                     for state in (False, True)}
            for i in range(n):
                want = not g[i, 0]  # the other state than the window's first command
                j = int(first[want][i])
                if j < n:
                    events.append((rows[i], a, rows[j], int(np.flatnonzero(g[j] == want)[0])))
    if events:
        ev = np.asarray(events)
        pos = gripper_positions(np.asarray(actions[ev[:, 2], ev[:, 3]], np.float64))  # (E, 2, 3)
        out[ev[:, 0], ev[:, 1]] = pos[np.arange(len(ev)), ev[:, 1]]
    return out


def warp_chunk(chunk, demo_proprio, demo_goal, query_proprio, query_goal, settle: float = 0.02,
               max_shift: float = 0.15, min_shift: float = 0.0, two_handed: str = "recorded") -> np.ndarray:
    """(k, 14) demo joint targets → (k, 14) joint targets for the query (module docstring); goals (2, 3) [m].
    ``min_shift`` [m]: an arm whose correction is smaller than this is replayed as recorded (its joint targets
    unchanged, not carried over by IK): a goal estimate is itself a centimetre or so off, and where the nearest
    demo's goal is already closer than that, bending its path only adds that error. ``two_handed``: "recorded"
    replays a window whose chunk starts with both grippers commanded closed (a bar lifted with both arms) as recorded:
    each arm's goal is estimated on its own, and two independent centimetre errors tilt what both hands hold, which
    the lift's "level" check fails (DualArmLift 44/50 replayed as recorded, 24/50 warped per arm,
    results/goal_localizer/); "warp" warps each arm all the same."""
    if two_handed not in ("recorded", "warp"):
        raise ValueError(f"two_handed must be 'recorded' or 'warp', got {two_handed!r}")
    chunk = np.array(chunk, np.float64)
    demo_proprio = np.asarray(demo_proprio, np.float64)
    query_proprio = np.asarray(query_proprio, np.float64)
    # commanded, not measured: a held object keeps the measured fingers half open
    if two_handed == "recorded" and all(chunk[0, GRIPPER_DIM[arm]] < 0.5 for arm in ARMS):
        return chunk
    d0, q0 = gripper_positions(demo_proprio), gripper_positions(query_proprio)
    gd, gq = np.asarray(demo_goal, np.float64).reshape(2, 3), np.asarray(query_goal, np.float64).reshape(2, 3)
    miss = (gq - q0) - (gd - d0)
    recorded = [arm for i, arm in enumerate(ARMS) if np.linalg.norm(miss[i]) < min_shift]
    if len(recorded) == len(ARMS):  # nothing to warp: no IK round trip
        return chunk
    ee = to_model(chunk[None], demo_proprio[None], "ee")[0]
    for i, arm in enumerate(ARMS):
        off = ARM_OFFSET[arm]
        shift = miss[i]
        n = np.linalg.norm(shift)
        if n > max_shift:
            shift = shift * (max_shift / n)
        way = gd[i] - d0[i]
        dp = ee[:, off:off + 3]
        if np.linalg.norm(way) < settle:
            a = np.ones(len(dp))
        else:
            a = np.clip(dp @ way / (way @ way), 0.0, 1.0)
        ee[:, off:off + 3] = dp + a[:, None] * shift
    out = to_robot(ee, query_proprio, "ee")
    for arm in recorded:
        off = ARM_OFFSET[arm]
        out[:, off:off + 7] = chunk[:, off:off + 7]
    return out


__all__ = ["GOAL_KINDS", "keyframe_goals", "warp_chunk", "window_goals"]

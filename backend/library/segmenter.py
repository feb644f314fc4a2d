"""Propose subtask boundaries for episodes without expert boundaries (teleoperation), from proprioception alone.

    templates = subtask_templates("SortCubes", seed=3)          # [(name, instruction), …] in task order
    spans = segment(episode, templates)                          # list[SubtaskSpan] tiling 0..T

The number and order of subtasks come from the task (``templates``); the segmenter only places the n − 1
boundaries. Expert boundaries sit where a subtask's success predicate has held for ``hold_steps`` steps, so each
subtask *kind* (keyed by its name) ends at a cue of the motion that makes its predicate true:

    grasp_* / receive_*        the closing gripper stalls on the object (both fingers touch)      → stall + hold
    place_* / place_in_*       the gripper opens over the target, the object falls and settles    → open + settle
    open_* / close_*           the gripper lets go of the drawer handle after pushing/pulling     → open + hold
    reach_*                    the open gripper enters the hover region above the next grasp point
    bring_* / carry_* / move_* the held object comes within reach of where the arm next comes to rest
                               (a minimum of the smoothed gripper speed)
    lift_*                     the held object rises ``lift_height`` above where it was grasped
    anything else              the next gripper event of either arm, else the next speed minimum

Cues are searched in order, each after the previous boundary, for the arm the subtask instruction names ("… with
the left gripper"), else for either arm. Positions of objects are not observed; the grasp point of the next close
stands in for the object ("reach"), and the next rest of the arm for a carry target ("bring").
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from backend.library.schema import EpisodeData, SubtaskSpan
from sim.constants import ARMS, GRIPPER_DIM

_ARM_WORD = re.compile(r"\b(left|right) (?:gripper|arm|hand)\b")


@dataclass
class SegmenterConfig:
    """Cue thresholds. Defaults mirror the task predicates of ``sim/tasks`` and were checked against the scripted
    experts' boundaries (``bench/segmenter_eval.py``).

    Args:
        command_threshold: a gripper command crossing it is a close (downwards) or open (upwards) event.
        stall_rate: closing slower than this [opening/step] means the fingers are stopped by an object.
        min_grip: a close that ends below this opening held nothing (a missed grasp) and is skipped.
        hold_steps: a geometric cue must hold this many consecutive steps (as ``Subtask.hold_steps``).
        grasp_offset: boundary − stall [steps]: both fingers touch a step or two before they stop, then the
            predicate holds ``hold_steps``.
        place_offset: boundary − open command [steps]: the object is let go, falls, settles (speed < 5 cm/s).
        place_in_offset: the same for ``place_in_*`` (a drawer tray): the cube takes a few steps longer to settle.
        letgo_offset: boundary − open command [steps] for a fixture (drawer handle): only the fingers must leave.
        reach_offset / bring_offset / lift_offset: boundary − first frame of the geometric cue's run [steps].
        hover_radius / hover_low / hover_high: the "above" region [m] over the grasp point (``predicates.above``).
        near_radius: a carried object counts as arrived this close [m] to where the arm next rests.
        lift_height: rise [m] above the grasp height that completes a lift.
        smooth: window [steps] of the gripper speed (central difference of positions).
        rest_speed: a speed minimum below this [m/s] is a rest.
        min_travel: the arm must have moved this far [m] before a rest counts, and a grasp must have carried
            its gripper this far before its release completes a place/open/close (a re-grasp does not).
    """

    command_threshold: float = 0.5
    stall_rate: float = 0.01
    min_grip: float = 0.05
    hold_steps: int = 3
    grasp_offset: int = 2
    place_offset: int = 10
    place_in_offset: int = 12
    letgo_offset: int = 3
    reach_offset: int = 1
    bring_offset: int = 2
    lift_offset: int = 3
    hover_radius: float = 0.025
    hover_low: float = 0.04
    hover_high: float = 0.16
    near_radius: float = 0.06
    lift_height: float = 0.08
    smooth: int = 5
    rest_speed: float = 0.05
    min_travel: float = 0.04
    kinds: tuple[tuple[str, str], ...] = (
        (r"^(grasp|receive|pick|grab)_", "grasp"),
        (r"^place_in_", "place_in"),
        (r"^place_", "place"),
        (r"^(open|close|push|pull)_", "letgo"),
        (r"^(reach|approach)_", "reach"),
        (r"^(bring|carry|move)_", "bring"),
        (r"^(lift|raise)_", "lift"),
        (r"^release_", "letgo"),
    )

    def __post_init__(self):
        if not 0.0 < self.command_threshold < 1.0:
            raise ValueError(f"command_threshold must be in (0, 1), got {self.command_threshold}")
        if self.smooth < 1 or self.hold_steps < 0:
            raise ValueError("smooth must be ≥ 1 and hold_steps ≥ 0")
        if not self.hover_low < self.hover_high:
            raise ValueError("hover_low must be below hover_high")

    def kind(self, name: str) -> str:
        for pattern, kind in self.kinds:
            if re.search(pattern, name):
                return kind
        return "other"


@dataclass
class Cue:
    """Why a boundary sits where it does (for inspection and the evaluation)."""

    subtask: str
    kind: str
    arm: str | None
    frame: int
    rule: str  # the rule that fired, or "fallback: …"


@dataclass
class Segmentation:
    spans: list[SubtaskSpan]
    cues: list[Cue] = field(default_factory=list)

    @property
    def boundaries(self) -> list[int]:
        return [s.start for s in self.spans[1:]]


# --- templates -------------------------------------------------------------------------------------------------------
@lru_cache(maxsize=1024)  # names only (a few hundred bytes a draw); no env is kept
def _templates(task: str, seed: int) -> tuple[tuple[str, str], ...]:
    from sim import EnvConfig, make_env

    env = make_env(task, EnvConfig(render=False))  # ~0.4 s: the task's reset needs its scene
    try:
        env.reset(seed)
        return tuple((s.name, s.instruction) for s in env.episode.subtasks)
    finally:
        env.close()


def subtask_templates(task: str, seed: int | None = None) -> list[tuple[str, str]]:
    """(name, instruction) of each subtask of ``task`` in order, as a reset with ``seed`` draws them (the order and
    the arms of some tasks depend on the seed; without one, seed 0's draw is returned). A caller that holds an env
    reset to that seed has them already: ``[(s.name, s.instruction) for s in env.episode.subtasks]``."""
    return list(_templates(task, 0 if seed is None else int(seed)))


# --- signals ---------------------------------------------------------------------------------------------------------
@dataclass
class _Signals:
    cmd: dict[str, np.ndarray]  # arm → (T,) gripper command
    opening: dict[str, np.ndarray]  # arm → (T,) measured opening
    pos: dict[str, np.ndarray]  # arm → (T, 3) gripper position [m]
    speed: dict[str, np.ndarray]  # arm → (T,) smoothed gripper speed [m/s]
    closes: dict[str, list[int]]  # arm → frames of close events
    opens: dict[str, list[int]]

    @property
    def length(self) -> int:
        return len(self.cmd[ARMS[0]])


def _signals(ep: EpisodeData, cfg: SegmenterConfig) -> _Signals:
    cmd, opening, pos, speed, closes, opens = {}, {}, {}, {}, {}, {}
    for k, arm in enumerate(ARMS):
        c = np.asarray(ep.actions[:, GRIPPER_DIM[arm]], np.float64)
        cmd[arm], opening[arm] = c, np.asarray(ep.proprio[:, GRIPPER_DIM[arm]], np.float64)
        pos[arm] = np.asarray(ep.gripper_pos[:, k], np.float64)
        # Central difference over the smoothing window: zero-mean jitter (noisy commands) cancels in the
        # displacement, where averaging per-step speeds would add it up.
        h = max(cfg.smooth // 2, 1)
        padded = np.pad(pos[arm], ((h, h), (0, 0)), mode="edge")
        speed[arm] = np.linalg.norm(padded[2 * h :] - padded[: -2 * h], axis=-1) * ep.fps / (2 * h)
        below = c < cfg.command_threshold
        closes[arm] = [int(t) for t in np.flatnonzero(below[1:] & ~below[:-1]) + 1]
        opens[arm] = [int(t) for t in np.flatnonzero(~below[1:] & below[:-1]) + 1]
    return _Signals(cmd, opening, pos, speed, closes, opens)


def _stall(sig: _Signals, arm: str, t_close: int, cfg: SegmenterConfig) -> int | None:
    """First frame after a close where the fingers stop closing; None if they closed on nothing."""
    o = sig.opening[arm]
    end = min(sig.length - 1, t_close + 60)
    for t in range(t_close + 1, end):
        if o[t] - o[t + 1] < cfg.stall_rate and o[t] < o[t_close] - cfg.stall_rate:
            return t if o[t] > cfg.min_grip else None
        if sig.cmd[arm][t] >= cfg.command_threshold:  # re-opened before stalling
            return None
    return None


def _grasps(sig: _Signals, arms, after: int, cfg: SegmenterConfig) -> list[tuple[int, int, str]]:
    """(stall frame, close frame, arm) of successful grasps by ``arms`` that close at or after ``after``."""
    out = []
    for arm in arms:
        for tc in sig.closes[arm]:
            if tc >= after:
                ts = _stall(sig, arm, tc, cfg)
                if ts is not None:
                    out.append((ts, tc, arm))
    return sorted(out)


def _holding(sig: _Signals, at: int, cfg: SegmenterConfig) -> list[str]:
    """Arms whose gripper is commanded closed at frame ``at``."""
    return [a for a in ARMS if sig.cmd[a][min(at, sig.length - 1)] < cfg.command_threshold]


# --- rules: each returns (frame, rule) or None ----------------------------------------------------------------------
def _rule_grasp(sig, arms, prev, cfg):
    g = _grasps(sig, arms, prev, cfg)
    if g:
        ts, _, arm = g[0]
        return ts + cfg.grasp_offset, f"grasp stall of {arm} at {ts}", arm
    return None


def _open_after_grasp(sig, arms, prev, cfg):
    """First open event (of ``arms``) after ``prev`` that ends a grasp which carried the gripper ≥ ``min_travel``
    (an open that ends a grasp that moved nothing is a re-grasp, not a release)."""
    best = None
    for arm in arms:
        for to in sig.opens[arm]:
            closes = [tc for tc in sig.closes[arm] if tc < to]
            if to <= prev or not closes:
                continue
            p = sig.pos[arm]
            if np.linalg.norm(p[closes[-1] : to + 1] - p[closes[-1]], axis=1).max() >= cfg.min_travel:
                if best is None or to < best[0]:
                    best = (to, arm)
                break
    return best


def _rule_open(offset_field: str):
    """A boundary ``cfg.<offset_field>`` steps after the first gripper opening that follows a real grasp."""

    def rule(sig, arms, prev, cfg):
        hit = _open_after_grasp(sig, arms, prev, cfg)
        if hit:
            return hit[0] + getattr(cfg, offset_field), f"open of {hit[1]} at {hit[0]}", hit[1]
        return None

    return rule


def _rule_reach(sig, arms, prev, cfg):
    g = _grasps(sig, arms, prev, cfg)
    if not g:
        return None
    ts, tc, arm = g[0]
    target = sig.pos[arm][tc]  # the grasp point stands in for the object
    p = sig.pos[arm][prev:tc]
    dz = p[:, 2] - target[2]
    inside = ((np.linalg.norm(p[:, :2] - target[:2], axis=1) < cfg.hover_radius)
              & (dz > cfg.hover_low) & (dz < cfg.hover_high) & (sig.opening[arm][prev:tc] > 0.5))
    first = _first_run(inside, cfg.hold_steps)
    if first is None:
        return None
    return prev + first + cfg.reach_offset, f"hover over the grasp point of {arm} at {tc}", arm


def _rule_bring(sig, arms, prev, cfg):
    held = _holding(sig, prev, cfg)
    arms = [a for a in arms if a in held] or held or list(arms)
    best = None
    for arm in arms:
        rest = _next_rest(sig, arm, prev, cfg)
        if rest is None:
            continue
        d = np.linalg.norm(sig.pos[arm][prev:rest] - sig.pos[arm][rest], axis=1)
        first = _first_run(d < cfg.near_radius, cfg.hold_steps)
        if first is not None and (best is None or prev + first < best[0]):
            best = (prev + first + cfg.bring_offset, f"within {cfg.near_radius} m of the rest of {arm} at {rest}", arm)
    return best


def _rule_lift(sig, arms, prev, cfg):
    held = _holding(sig, prev, cfg)
    arms = [a for a in arms if a in held] or held or list(arms)
    best = None
    for arm in arms:
        z = sig.pos[arm][prev:, 2]
        first = _first_run(z > z[0] + cfg.lift_height, cfg.hold_steps)
        if first is not None and (best is None or prev + first < best[0]):
            best = (prev + first + cfg.lift_offset, f"{arm} rose {cfg.lift_height} m", arm)
    return best


def _rule_other(sig, arms, prev, cfg):
    events = sorted((t, a) for a in arms for t in sig.closes[a] + sig.opens[a] if t > prev)
    if events:
        t, a = events[0]
        return t + cfg.hold_steps, f"gripper event of {a} at {t}", a
    rests = [r for a in arms if (r := _next_rest(sig, a, prev, cfg)) is not None]
    if rests:
        return min(rests), "speed minimum", None
    return None


_RULES = {"grasp": _rule_grasp, "place": _rule_open("place_offset"), "place_in": _rule_open("place_in_offset"),
          "letgo": _rule_open("letgo_offset"), "reach": _rule_reach,
          "bring": _rule_bring, "lift": _rule_lift, "other": _rule_other}


def _first_run(mask: np.ndarray, n: int) -> int | None:
    """Index of the first run of ``n`` consecutive True values."""
    run = 0
    for i, m in enumerate(mask):
        run = run + 1 if m else 0
        if run >= max(n, 1):
            return i - max(n, 1) + 1
    return None


def _next_rest(sig: _Signals, arm: str, prev: int, cfg: SegmenterConfig) -> int | None:
    """First local minimum of the smoothed speed below ``rest_speed`` once the arm is ``min_travel`` away from
    where it was at ``prev``."""
    v, p = sig.speed[arm], sig.pos[arm]
    away = np.flatnonzero(np.linalg.norm(p[prev:] - p[prev], axis=1) >= cfg.min_travel)
    if not len(away):
        return None
    for t in range(prev + int(away[0]), len(v) - 1):
        if v[t] < cfg.rest_speed and v[t] <= v[t - 1] and v[t] <= v[t + 1]:
            return t
    return None


# --- entry points ----------------------------------------------------------------------------------------------------
def arm_of(instruction: str) -> str | None:
    """The arm an instruction names ("… with the left gripper"), if exactly one."""
    arms = set(_ARM_WORD.findall(instruction))
    return arms.pop() if len(arms) == 1 else None


def segment_detailed(ep: EpisodeData, templates, config: SegmenterConfig | None = None) -> Segmentation:
    """Boundaries and the cue behind each. ``templates``: [(name, instruction), …] (or ``SubtaskSpan``/``Subtask``
    objects) in task order."""
    cfg = config or SegmenterConfig()
    pairs = [(t.name, t.instruction) if hasattr(t, "name") else (str(t[0]), str(t[1])) for t in templates]
    if not pairs:
        raise ValueError("need at least one subtask template")
    n, T = len(pairs), ep.length
    if T < n:
        raise ValueError(f"episode of {T} frames cannot hold {n} subtasks")
    sig = _signals(ep, cfg)
    starts, cues, prev = [0], [], 0
    for i, (name, instr) in enumerate(pairs[:-1]):
        kind, arm = cfg.kind(name), arm_of(instr)
        arms = [arm] if arm else list(ARMS)
        hit = _RULES[kind](sig, arms, prev, cfg)
        if hit is None and kind != "other":
            hit = _rule_other(sig, arms, prev, cfg)
            hit = hit and (hit[0], "fallback: " + hit[1], hit[2])
        remaining = n - 1 - i  # subtasks still to start after this boundary, each needs ≥ 1 frame
        if hit is None:
            frame, rule, used = prev + (T - prev) // (remaining + 1), "fallback: even split", None
        else:
            frame, rule, used = hit
        frame = int(np.clip(frame, prev + 1, T - remaining))
        starts.append(frame)
        cues.append(Cue(name, kind, used, frame, rule))
        prev = frame
    ends = starts[1:] + [T]
    spans = [SubtaskSpan(nm, ins, s, e) for (nm, ins), s, e in zip(pairs, starts, ends)]
    return Segmentation(spans, cues)


def segment(ep: EpisodeData, templates, config: SegmenterConfig | None = None) -> list[SubtaskSpan]:
    """Subtask spans (tiling 0..T, in template order) proposed from gripper events and gripper motion."""
    return segment_detailed(ep, templates, config).spans


def match_boundaries(pred, true, tolerance: int = 5) -> int:
    """Boundaries matched one-to-one within ±``tolerance`` frames (greedy over the closest pairs)."""
    pairs = sorted((abs(p - t), i, j) for i, p in enumerate(pred) for j, t in enumerate(true)
                   if abs(p - t) <= tolerance)
    used_p, used_t, hits = set(), set(), 0
    for _, i, j in pairs:
        if i not in used_p and j not in used_t:
            used_p.add(i)
            used_t.add(j)
            hits += 1
    return hits


def boundary_scores(tp: int, n_pred: int, n_true: int) -> dict:
    precision = tp / n_pred if n_pred else 1.0
    recall = tp / n_true if n_true else 1.0
    f1 = 2 * precision * recall / (precision + recall) if precision + recall else 0.0
    return {"precision": precision, "recall": recall, "f1": f1, "tp": tp, "n_pred": n_pred, "n_true": n_true}


__all__ = [
    "Cue", "SegmenterConfig", "Segmentation", "arm_of", "boundary_scores", "match_boundaries", "segment",
    "segment_detailed", "subtask_templates",
]

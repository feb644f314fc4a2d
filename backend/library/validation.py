"""Checks an episode and its micro-demos pass before the library writes anything (``InvalidEpisode`` names what is
wrong). ``span_error`` is shared with the API's ``EpisodeIn`` (``backend/api/schemas/library.py``)."""

from __future__ import annotations

import re
from typing import Iterable

import numpy as np

from backend.library.errors import InvalidEpisode
from backend.library.partitions import SEED_MAX
from backend.library.schema import EpisodeData, MicroDemo
from sim.constants import ACTION_DIM, ARMS, PROPRIO_DIM

EPISODE_ID_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,127}$")


def span_error(spans: Iterable, t: int) -> str | None:
    """What is wrong with subtask spans (anything with ``name``, ``start``, ``end``) over ``t`` frames, or None:
    each must lie inside [0, T), and they must be ordered and must not overlap."""
    prev_end = 0
    for i, s in enumerate(spans):
        if not (0 <= s.start < s.end <= t):
            return f"subtasks[{i}] ({s.name!r}): span [{s.start}, {s.end}) must satisfy 0 <= start < end <= T = {t}"
        if s.start < prev_end:
            return (f"subtasks[{i}] ({s.name!r}): starts at {s.start}, before the previous subtask ends ({prev_end}); "
                    "spans must be ordered and must not overlap")
        prev_end = s.end
    return None


def validate_episode(ep: EpisodeData) -> None:
    """Checks beyond ``EpisodeData.__post_init__``: id, seed and fps in range (the int64 columns written last must
    not overflow after the frames are written), array shapes, subtask spans inside [0, T) and ordered."""
    if not EPISODE_ID_RE.match(ep.episode_id or ""):
        raise InvalidEpisode(f"episode_id {ep.episode_id!r}: expected 1-128 characters [A-Za-z0-9._-], "
                             "starting with a letter or digit")
    if ep.seed is not None and (isinstance(ep.seed, bool) or not isinstance(ep.seed, (int, np.integer))
                                or not 0 <= int(ep.seed) <= SEED_MAX):
        raise InvalidEpisode(f"seed {ep.seed!r}: expected an integer in 0..{SEED_MAX}")
    if isinstance(ep.fps, bool) or not isinstance(ep.fps, (int, np.integer)) or not 1 <= int(ep.fps) <= 1000:
        raise InvalidEpisode(f"fps {ep.fps!r}: expected an integer in 1..1000")
    t = ep.length
    for name, arr, shape in (("actions", ep.actions, (t, ACTION_DIM)), ("proprio", ep.proprio, (t, PROPRIO_DIM)),
                             ("gripper_pos", ep.gripper_pos, (t, len(ARMS), 3)),
                             ("executed", ep.executed, (t, ACTION_DIM))):
        if arr is not None and tuple(np.shape(arr)) != shape:
            raise InvalidEpisode(f"{name}: expected shape {_shape_text(shape)}, got {tuple(np.shape(arr))}")
    err = span_error(ep.subtasks, t)
    if err:
        raise InvalidEpisode(err)


def _shape_text(shape: tuple) -> str:
    return "(T, " + ", ".join(str(d) for d in shape[1:]) + ")"


def validate_demos(ep: EpisodeData, demos: list[MicroDemo]) -> None:
    """Each micro-demo belongs to ``ep``, has a unique id, a subtask of ``ep`` and actions (k, 14), waypoints
    (k, 2, 3), proprio (14,)."""
    seen = set()
    for d in demos:
        if d.episode_id != ep.episode_id:
            raise InvalidEpisode(f"micro-demo {d.demo_id!r} belongs to episode {d.episode_id!r}, not {ep.episode_id!r}")
        if d.demo_id in seen:
            raise InvalidEpisode(f"duplicate micro-demo id {d.demo_id!r}")
        seen.add(d.demo_id)
        if not 0 <= d.subtask_index < len(ep.subtasks):
            raise InvalidEpisode(f"micro-demo {d.demo_id!r}: subtask_index {d.subtask_index} out of range")
        k = len(d.actions)
        if (np.shape(d.actions) != (k, ACTION_DIM) or np.shape(d.waypoints) != (k, len(ARMS), 3)
                or np.shape(d.proprio) != (PROPRIO_DIM,)):
            raise InvalidEpisode(f"micro-demo {d.demo_id!r}: expected actions (k, 14), waypoints (k, 2, 3), proprio "
                                 f"(14,); got {np.shape(d.actions)}, {np.shape(d.waypoints)}, {np.shape(d.proprio)}")


__all__ = ["EPISODE_ID_RE", "span_error", "validate_demos", "validate_episode"]

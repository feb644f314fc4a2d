"""A stored episode as a rerun recording, written on demand and cached: what "Open in rerun" replays for a library
episode that was never recorded live (generated and imported episodes have frames, not ``.rrd`` files).

    path = episode_recording(library, "DualArmLift-expert-7", cache_dir, window=(120, 136), demo_id="…/1/120")

The file holds every frame of the episode on the ``step`` timeline (camera images where the cameras refreshed,
proprio, the labelled joint targets, both grippers' path, the subtask spans as the subtask series and text log),
and the micro-demo's frame range ``window`` as the ``retrieval/reference`` series (1 inside, 0 outside) plus a text
log line at its first frame, so the viewer shows at once which part of the episode was retrieved. The name holds
the episode id, the window and a hash of the episode's labels, so a relabel writes a new file and a second click
reuses the first one's.
"""

from __future__ import annotations

import hashlib
import json
import re
from pathlib import Path

import numpy as np
import rerun as rr

from backend.runtime.recording.rrd_writer import RunRecorder

REFERENCE_SERIES = "retrieval/reference"
REFERENCE_LOG = "retrieval/log"


def _name(episode_id: str, row: dict, window: tuple[int, int] | None) -> str:
    labels = json.dumps([row.get("instruction"), row.get("subtasks")], sort_keys=True, default=str)
    h = hashlib.sha1(labels.encode()).hexdigest()[:8]
    safe = re.sub(r"[^A-Za-z0-9_.-]+", "_", episode_id).strip("._") or "episode"
    win = f"_f{window[0]}-{window[1]}" if window else ""
    return f"{safe}{win}_{h}.rrd"


def episode_recording(library, episode_id: str, cache_dir: str | Path, window: tuple[int, int] | None = None,
                      demo_id: str | None = None) -> Path:
    """The cached ``.rrd`` of a library episode (written now if missing). Raises the library's ``NotFound`` for an
    unknown episode or one whose frames were not kept."""
    row = library.get_episode(episode_id)
    path = Path(cache_dir) / _name(episode_id, row, window)
    if path.is_file():
        return path
    ep = library.load_episode(episode_id)
    rec = RunRecorder(path)
    try:
        rec.log_episode(ep.instruction, [s.instruction for s in ep.subtasks], episode=episode_id, task=ep.task,
                        source=ep.source, partition=ep.partition,
                        **({"retrieved micro-demo": f"{demo_id} (frames {window[0]}–{window[1]})"} if window else {}))
        rec.log(REFERENCE_SERIES, rr.SeriesLines(names=["retrieved window"]), static=True)
        every = max(1, ep.camera_every)
        for t in range(ep.length):
            sub = next((i for i, s in enumerate(ep.subtasks) if s.start <= t < s.end), None)
            rec.log_step(t, images={k: v[t] for k, v in ep.images.items()} if t % every == 0 else None,
                         proprio=ep.proprio[t], target=ep.actions[t], gripper_pos=np.asarray(ep.gripper_pos[t]),
                         subtask_index=sub, subtask=None if sub is None else ep.subtasks[sub].instruction)
            if window is not None:
                rec.log(REFERENCE_SERIES, rr.Scalars(float(window[0] <= t <= window[1])))
                if t == window[0]:
                    rec.log(REFERENCE_LOG, rr.TextLog(f"retrieved micro-demo {demo_id or ''}: frames "
                                                      f"{window[0]}–{window[1]}", level=rr.TextLogLevel.INFO))
        return rec.close("episode from the library")
    except BaseException:
        rec.abort()
        raise


__all__ = ["REFERENCE_LOG", "REFERENCE_SERIES", "episode_recording"]

"""Find recordings on disk and read them back with ``rerun.chunk.RrdReader`` (no viewer needed).

    for info in list_recordings(recordings_dir()): print(info.name, info.size_bytes)
    summary = read_summary(path)        # entity paths, steps per entity, timelines
    summary.entities["cameras/overhead"] == 151
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from backend.library.config import RECORDINGS_DIR, default_data_dir
from backend.runtime.recording.rrd_writer import RRD_SUFFIX



def recordings_dir() -> Path:
    """``$ICIVLA_DATA_DIR/recordings``, or ``./data/recordings`` when the variable is unset."""
    return default_data_dir() / RECORDINGS_DIR


@dataclass(frozen=True)
class RecordingInfo:
    name: str  # file name, e.g. "20261215-041203_expert_SingleArmGrasp_seed0.rrd"
    path: Path
    size_bytes: int
    modified: float  # mtime [s since the epoch]


def list_recordings(directory: str | Path) -> list[RecordingInfo]:
    """Finished ``.rrd`` files in ``directory``, newest first (``.rrd.tmp`` files in progress are ignored)."""
    out = []
    for p in Path(directory).glob(f"*{RRD_SUFFIX}"):
        try:
            st = p.stat()
        except FileNotFoundError:  # removed meanwhile
            continue
        if p.is_file():
            out.append(RecordingInfo(p.name, p, st.st_size, st.st_mtime))
    return sorted(out, key=lambda r: (r.modified, r.name), reverse=True)


def find_recording(directory: str | Path, name: str) -> Path:
    """The recording called ``name`` in ``directory``; raises ``FileNotFoundError`` for anything else (no paths)."""
    if not name.endswith(RRD_SUFFIX) or Path(name).name != name or name.startswith("."):
        raise FileNotFoundError(f"not a recording name: {name!r}")
    path = Path(directory) / name
    if not path.is_file():
        raise FileNotFoundError(f"no recording {name!r}")  # no server path in the message
    return path


@dataclass
class RecordingSummary:
    """Args:
    entities: entity path (no leading "/") → number of distinct ``step`` values it was logged at (0: static only).
    timelines: every timeline seen.
    steps: the distinct ``step`` values over all entities, sorted.
    """

    entities: dict[str, int] = field(default_factory=dict)
    timelines: set[str] = field(default_factory=set)
    steps: list[int] = field(default_factory=list)


def read_summary(path: str | Path, timeline: str = "step") -> RecordingSummary:
    """Stream every chunk of the first recording in ``path`` and count what was logged where."""
    from rerun.chunk import RrdReader

    per_entity: dict[str, set[int]] = {}
    timelines: set[str] = set()
    for chunk in RrdReader(path).stream():
        entity = chunk.entity_path.lstrip("/")
        if entity.startswith("__"):  # rerun's own (recording properties)
            continue
        steps = per_entity.setdefault(entity, set())
        timelines.update(chunk.timeline_names)
        if not chunk.is_static and timeline in chunk.timeline_names:
            steps.update(int(v) for v in chunk.to_record_batch().column(timeline).to_pylist() if v is not None)
    all_steps = sorted(set().union(*per_entity.values())) if per_entity else []
    return RecordingSummary({e: len(s) for e, s in per_entity.items()}, timelines, all_steps)


def read_texts(path: str | Path, entity: str) -> list[str]:
    """The ``TextLog`` / ``TextDocument`` texts logged at ``entity``, in file order."""
    from rerun.chunk import RrdReader

    out: list[str] = []
    for chunk in RrdReader(path).stream():
        if chunk.entity_path.lstrip("/") != entity.lstrip("/"):
            continue
        rb = chunk.to_record_batch()
        for name in rb.schema.names:
            if name.endswith(":text"):
                for v in rb.column(name).to_pylist():
                    out += v if isinstance(v, list) else [v]
    return out

"""Arrow schemas of the library's three LanceDB tables, and conversions between their rows and the in-memory records.

``demos``     one row per micro-demonstration (``MicroDemo``) + thumbnails + the retriever's vector + a pointer to the
              source episode's frames.
``episodes``  one row per episode (metadata and subtask spans, no frames).
``history``   the commit log: one row per operation, naming the ``demos``/``episodes`` table versions it produced.
              Readers see the tables at the versions of the last history row (see ``store.py``).

Arrays are stored as flat ``list<float32>`` and reshaped on read: ``actions`` (horizon, 14), ``waypoints``
(horizon, 2, 3). The vector column is a NULLABLE ``fixed_size_list<float32>[dim]``: LanceDB 0.40 stores null vectors
and vector search skips them, so no sentinel is needed; ``has_vector`` is computed on read (``vector IS NOT NULL``).
"""

from __future__ import annotations

from datetime import datetime, timezone

import numpy as np
import pyarrow as pa

from backend.library.schema import EpisodeData, MicroDemo, SubtaskSpan

ACTION_DIM = 14
DEMOS, EPISODES, HISTORY = "demos", "episodes", "history"

IMAGE_LIST = pa.list_(pa.struct([("camera", pa.string()), ("jpeg", pa.binary())]))
SPAN_LIST = pa.list_(pa.struct([("name", pa.string()), ("instruction", pa.string()), ("start", pa.int32()),
                                ("end", pa.int32())]))
TIMESTAMP = pa.timestamp("us", tz="UTC")

# Columns a listing needs: everything small (no images, arrays or vector).
SUMMARY_COLUMNS = [
    "demo_id", "episode_id", "task", "partition", "source", "global_instruction", "subtask_name",
    "subtask_instruction", "subtask_index", "start", "horizon", "phase", "action_text", "dataset_path",
    "episode_index",
]
EPISODE_SUMMARY_COLUMNS = [
    "episode_id", "task", "source", "partition", "instruction", "subtasks", "length", "n_demos", "success", "seed",
    "fps", "created_at", "dataset_path", "dataset_format", "episode_index",
]


def demos_schema(vector_dim: int) -> pa.Schema:
    return pa.schema([
        pa.field("demo_id", pa.string(), nullable=False),
        pa.field("episode_id", pa.string(), nullable=False),
        pa.field("added_seq", pa.int64(), nullable=False),  # history seq of the add: stable listing order
        pa.field("task", pa.string()),
        pa.field("partition", pa.string()),
        pa.field("source", pa.string()),
        pa.field("global_instruction", pa.string()),
        pa.field("subtask_name", pa.string()),
        pa.field("subtask_instruction", pa.string()),
        pa.field("subtask_index", pa.int32()),
        pa.field("start", pa.int32()),  # first frame of the window in the source episode
        pa.field("horizon", pa.int32()),  # k: number of actions (and waypoints) in the chunk
        pa.field("phase", pa.float32()),
        pa.field("proprio", pa.list_(pa.float32(), ACTION_DIM)),
        pa.field("actions", pa.list_(pa.float32())),  # (k, 14) flattened
        pa.field("action_text", pa.string()),
        pa.field("waypoints", pa.list_(pa.float32())),  # (k, 2, 3) flattened, normalised to [0, 1]
        pa.field("images", IMAGE_LIST),  # JPEGs at the window start, as the micro-demo carries them
        pa.field("thumbnails", IMAGE_LIST),  # small JPEGs of the same cameras, for the UI
        pa.field("vector", pa.list_(pa.float32(), vector_dim), nullable=True),  # retriever embedding; null until set
        pa.field("dataset_path", pa.string(), nullable=True),  # where the episode's frames live (relative to data dir)
        pa.field("episode_index", pa.int32(), nullable=True),  # the episode's index in that dataset
    ])


EPISODES_SCHEMA = pa.schema([
    pa.field("episode_id", pa.string(), nullable=False),
    pa.field("added_seq", pa.int64(), nullable=False),
    pa.field("task", pa.string()),
    pa.field("source", pa.string()),
    pa.field("partition", pa.string()),
    pa.field("instruction", pa.string()),
    pa.field("subtasks", SPAN_LIST),
    pa.field("length", pa.int32()),
    pa.field("n_demos", pa.int32()),
    pa.field("success", pa.bool_()),
    pa.field("seed", pa.int64(), nullable=True),
    pa.field("fps", pa.int32()),
    pa.field("created_at", TIMESTAMP),
    pa.field("dataset_path", pa.string(), nullable=True),
    pa.field("dataset_format", pa.string(), nullable=True),  # "lerobot_v3" | "npz" | None (no frames kept)
    pa.field("episode_index", pa.int32(), nullable=True),
])

HISTORY_SCHEMA = pa.schema([
    pa.field("seq", pa.int64(), nullable=False),
    pa.field("at", TIMESTAMP),
    pa.field("op", pa.string()),  # create | add | relabel | delete | set_vectors | compact | recover
    pa.field("episode_id", pa.string(), nullable=True),
    pa.field("note", pa.string()),
    pa.field("demos_version", pa.int64()),
    pa.field("episodes_version", pa.int64()),
    pa.field("n_demos", pa.int64()),
    pa.field("n_episodes", pa.int64()),
])


def now_utc() -> datetime:
    return datetime.now(timezone.utc)


def _images(d: dict[str, bytes]) -> list[dict]:
    return [{"camera": k, "jpeg": bytes(v)} for k, v in d.items()]


def demo_rows(demos: list[MicroDemo], thumbnails: list[dict[str, bytes]], added_seq: int, vector_dim: int,
              dataset_path: str | None, episode_index: int | None, vectors: np.ndarray | None = None) -> pa.Table:
    """Rows of the demos table; ``vectors`` (n, vector_dim) fills the vector column (None: null, set later)."""
    rows = []
    for i, (d, th) in enumerate(zip(demos, thumbnails, strict=True)):
        actions = np.asarray(d.actions, np.float32)
        rows.append({
            "demo_id": d.demo_id, "episode_id": d.episode_id, "added_seq": added_seq, "task": d.task,
            "partition": d.partition, "source": d.source, "global_instruction": d.global_instruction,
            "subtask_name": d.subtask_name, "subtask_instruction": d.subtask_instruction,
            "subtask_index": int(d.subtask_index), "start": int(d.start), "horizon": len(actions),
            "phase": float(d.phase), "proprio": np.asarray(d.proprio, np.float32).reshape(ACTION_DIM).tolist(),
            "actions": actions.reshape(-1).tolist(), "action_text": d.action_text,
            "waypoints": np.asarray(d.waypoints, np.float32).reshape(-1).tolist(), "images": _images(d.images),
            "thumbnails": _images(th),
            "vector": None if vectors is None else np.asarray(vectors[i], np.float32).tolist(), "dataset_path": dataset_path, "episode_index": episode_index,
        })
    return pa.Table.from_pylist(rows, schema=demos_schema(vector_dim))


def row_to_demo(row: dict) -> MicroDemo:
    k = int(row["horizon"])
    return MicroDemo(
        demo_id=row["demo_id"], episode_id=row["episode_id"], task=row["task"], partition=row["partition"],
        source=row["source"], global_instruction=row["global_instruction"], subtask_name=row["subtask_name"],
        subtask_instruction=row["subtask_instruction"], subtask_index=int(row["subtask_index"]),
        start=int(row["start"]), phase=float(row["phase"]), proprio=np.asarray(row["proprio"], np.float32),
        actions=np.asarray(row["actions"], np.float32).reshape(k, ACTION_DIM), action_text=row["action_text"],
        waypoints=np.asarray(row["waypoints"], np.float32).reshape(k, 2, 3),
        images={im["camera"]: im["jpeg"] for im in (row.get("images") or [])},
    )


def episode_row(ep: EpisodeData, n_demos: int, added_seq: int, dataset_path: str | None, dataset_format: str | None,
                episode_index: int | None) -> pa.Table:
    row = {
        "episode_id": ep.episode_id, "added_seq": added_seq, "task": ep.task, "source": ep.source,
        "partition": ep.partition, "instruction": ep.instruction, "subtasks": spans_to_rows(ep.subtasks),
        "length": ep.length, "n_demos": n_demos, "success": bool(ep.success),
        "seed": None if ep.seed is None else int(ep.seed), "fps": int(ep.fps), "created_at": now_utc(),
        "dataset_path": dataset_path, "dataset_format": dataset_format, "episode_index": episode_index,
    }
    return pa.Table.from_pylist([row], schema=EPISODES_SCHEMA)


def spans_to_rows(spans: list[SubtaskSpan]) -> list[dict]:
    return [{"name": s.name, "instruction": s.instruction, "start": int(s.start), "end": int(s.end)} for s in spans]


def rows_to_spans(rows: list[dict]) -> list[SubtaskSpan]:
    return [SubtaskSpan(r["name"], r["instruction"], int(r["start"]), int(r["end"])) for r in rows or []]


def sql_str(value: str) -> str:
    """A SQL string literal (single quotes doubled)."""
    return "'" + str(value).replace("'", "''") + "'"

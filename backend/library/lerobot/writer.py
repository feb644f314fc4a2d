"""Write episodes as a LeRobot v3 dataset (layout in ``lerobot.layout``): encode an episode's cameras, append
episodes to data/ and videos/ files that roll over at episode boundaries, then write meta/.

A dataset is written into a hidden sibling directory and renamed into place when complete (``atomic_dir``), so an
interrupted write never leaves a half-written dataset at ``out_dir``.
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from backend.library.atomic_dir import move_into_place, partial_dir, remove_stale_partials
from backend.library.lerobot.layout import (
    ACTION, CHUNKS_SIZE, CODEBASE_VERSION, DATA_FILE_MB, DATA_PATH, EPISODES_PATH, EXECUTED_ACTION, INFO_PATH,
    NO_SUBTASK, OBS_GRIPPER_POS, OBS_STATE, ROBOT_TYPE, STATS_PATH, SUBTASK_INDEX, SUBTASKS_PATH, TASKS_PATH,
    VIDEO_FILE_MB, VIDEO_PATH, image_key, info_features,
)
from backend.library.lerobot.stats import aggregate_stats, feature_stats, image_stats
from backend.library.lerobot.video import VideoConcatenator, VideoConfig, decode_frames, encode_frames
from backend.library.schema import FPS, EpisodeData


@dataclass
class EncodedEpisode:
    """An episode whose camera frames are already encoded to one mp4 per camera (made where it was recorded, so
    encoding runs in parallel), ready to be appended to a dataset. ``episode.images`` is empty."""

    episode: EpisodeData
    videos: dict[str, str]  # camera → single-episode mp4
    image_shapes: dict[str, tuple[int, int, int]]  # camera → (H, W, 3)
    image_stats: dict[str, dict[str, np.ndarray]]  # camera → per-channel stats (image_stats)

    def video_bytes(self) -> int:
        return sum(os.path.getsize(p) for p in self.videos.values())


def encode_episode(ep: EpisodeData, work_dir: str | Path, video: VideoConfig = VideoConfig()) -> EncodedEpisode:
    """Encode ``ep``'s cameras into ``work_dir/<camera>.mp4`` and drop the raw frames from the returned episode."""
    if not ep.images:
        raise ValueError(f"episode {ep.episode_id} has no camera images")
    work = Path(work_dir)
    work.mkdir(parents=True, exist_ok=True)
    videos, shapes, stats = {}, {}, {}
    for cam, frames in ep.images.items():
        frames = np.asarray(frames)
        path = work / f"{cam}.mp4"
        encode_frames(path, frames, ep.fps, video)
        decoded = decode_frames(path, 0.0, len(frames) / ep.fps, ep.fps)  # stats of what a reader will decode
        videos[cam], shapes[cam], stats[cam] = str(path), tuple(frames.shape[1:]), image_stats(decoded)
    return EncodedEpisode(replace(ep, images={}), videos, shapes, stats)


def _jsonable(stats: dict) -> dict:
    return {k: {s: np.asarray(v).tolist() for s, v in d.items()} for k, d in stats.items()}


def _fixed_list(values: np.ndarray, dim: int) -> pa.Array:
    flat = pa.array(np.ascontiguousarray(values, dtype=np.float32).reshape(-1), type=pa.float32())
    return pa.FixedSizeListArray.from_arrays(flat, dim)


def _index_parquet(path: Path, index_name: str, value_name: str, names: list[str]) -> None:
    """A two-column table that pandas reads back as a DataFrame indexed by ``index_name`` with one column
    ``value_name`` (how LeRobot writes meta/tasks.parquet with ``DataFrame.to_parquet``), without needing pandas."""
    table = pa.table({value_name: pa.array(range(len(names)), pa.int64()), index_name: pa.array(names, pa.string())})
    pandas_meta = {
        "index_columns": [index_name],
        "column_indexes": [{"name": None, "field_name": None, "pandas_type": "unicode", "numpy_type": "object",
                            "metadata": {"encoding": "UTF-8"}}],
        "columns": [
            {"name": value_name, "field_name": value_name, "pandas_type": "int64", "numpy_type": "int64",
             "metadata": None},
            {"name": index_name, "field_name": index_name, "pandas_type": "unicode", "numpy_type": "object",
             "metadata": None},
        ],
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.2.3",
    }
    table = table.replace_schema_metadata({b"pandas": json.dumps(pandas_meta).encode()})
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(table, path)


def _next_file(chunk: int, file: int, chunks_size: int) -> tuple[int, int]:
    return (chunk + 1, 0) if file == chunks_size - 1 else (chunk, file + 1)


@dataclass
class _VideoTrack:
    key: str
    chunk: int = 0
    file: int = 0
    bytes: int = 0
    writer: VideoConcatenator | None = None


class DatasetWriter:
    """Appends episodes to a new LeRobot v3 dataset; ``close()`` writes the metadata and moves it into place.

        with DatasetWriter("data/library") as w:
            for ep in episodes:
                w.add(ep)              # or w.add_encoded(encode_episode(ep, tmp)) from a worker

    Args:
        out_dir: the dataset directory to create.
        fps: frame rate of every episode [Hz].
        video: how camera frames are encoded (``add``) — ``add_encoded`` takes what its caller encoded.
        overwrite: replace an existing ``out_dir`` (only once the new dataset is complete).
        atomic: build in a hidden sibling directory and rename at the end; False writes into ``out_dir`` directly
            (for a caller that is itself building inside a temporary directory).
        data_files_size_in_mb / video_files_size_in_mb / chunks_size: when files roll over.
    """

    def __init__(self, out_dir: str | Path, fps: int = FPS, video: VideoConfig = VideoConfig(),
                 overwrite: bool = False, atomic: bool = True, robot_type: str = ROBOT_TYPE,
                 data_files_size_in_mb: float = DATA_FILE_MB, video_files_size_in_mb: float = VIDEO_FILE_MB,
                 chunks_size: int = CHUNKS_SIZE):
        self.out_dir = Path(out_dir)
        if atomic and self.out_dir.exists() and not overwrite:
            raise FileExistsError(f"{self.out_dir} exists; pass overwrite=True to replace it")
        if not atomic and self.out_dir.exists() and any(self.out_dir.iterdir()):
            raise FileExistsError(f"{self.out_dir} is not empty (a non-atomic writer needs a new directory)")
        self.fps, self.video, self.overwrite, self.atomic = fps, video, overwrite, atomic
        self.robot_type = robot_type
        self.data_mb, self.video_mb, self.chunks_size = data_files_size_in_mb, video_files_size_in_mb, chunks_size
        if atomic:
            remove_stale_partials(self.out_dir)
        self.root = partial_dir(self.out_dir) if atomic else self.out_dir
        self.root.mkdir(parents=True, exist_ok=not atomic)
        self._work = self.root / ".work"
        self._cameras: dict[str, tuple[int, int, int]] | None = None  # camera → (H, W, 3), from the first episode
        self._tasks: dict[str, int] = {}
        self._subtasks: dict[str, int] = {}
        self._episodes: list[dict] = []
        self._stats: list[dict] = []
        self._frames = 0
        self._data_chunk = self._data_file = 0
        self._data_bytes = 0
        self._data_writer: pq.ParquetWriter | None = None
        self._tracks: dict[str, _VideoTrack] = {}
        self._closed = False

    # context manager: a failure anywhere discards everything written so far
    def __enter__(self) -> "DatasetWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    @property
    def num_episodes(self) -> int:
        return len(self._episodes)

    def add(self, ep: EpisodeData) -> int:
        """Encode and append one episode; returns its episode_index."""
        work = self._work / f"ep-{len(self._episodes):06d}"
        enc = encode_episode(ep, work, self.video)
        try:
            return self.add_encoded(enc)
        finally:
            shutil.rmtree(work, ignore_errors=True)

    def add_encoded(self, enc: EncodedEpisode) -> int:
        """Append one already-encoded episode (its mp4 files are copied, not moved); returns its episode_index."""
        if self._closed:
            raise RuntimeError("writer is closed")
        ep = enc.episode
        if ep.fps != self.fps:
            raise ValueError(f"episode {ep.episode_id} runs at {ep.fps} Hz, dataset at {self.fps} Hz")
        if ep.length == 0:
            raise ValueError(f"episode {ep.episode_id} has no frames")
        cameras = dict(enc.image_shapes)
        if self._cameras is None:
            self._cameras = cameras
            self._tracks = {cam: _VideoTrack(image_key(cam)) for cam in cameras}
        elif cameras != self._cameras:
            raise ValueError(f"episode {ep.episode_id} has cameras {cameras}, the dataset {self._cameras}")

        index = len(self._episodes)
        task_index = self._tasks.setdefault(ep.instruction, len(self._tasks))
        sub_idx = np.full(ep.length, -1, np.int64)
        for s in ep.subtasks:
            sub_idx[max(s.start, 0) : min(s.end, ep.length)] = self._subtasks.setdefault(s.instruction,
                                                                                          len(self._subtasks))
        if (sub_idx < 0).any():  # frames outside every subtask: the explicit "none" entry, never index -1
            sub_idx[sub_idx < 0] = self._subtasks.setdefault(NO_SUBTASK, len(self._subtasks))
        row = {"episode_index": index, "tasks": [ep.instruction], "length": ep.length}
        cols = self._frame_columns(ep, index, task_index, sub_idx, self._frames)
        row.update(self._append_frames(cols))
        for cam, path in enc.videos.items():
            row.update(self._append_video(self._tracks[cam], path, ep.length))
        row.update({"meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0})

        stats = {k: feature_stats(v) for k, v in cols.items()}
        stats.update({image_key(c): s for c, s in enc.image_stats.items()})
        for key, st in stats.items():
            for name, v in st.items():
                row[f"stats/{key}/{name}"] = np.asarray(v).tolist()
        row.update({
            "episode_id": ep.episode_id, "task_family": ep.task, "partition": ep.partition, "source": ep.source,
            "seed": ep.seed, "success": bool(ep.success), "camera_every": int(ep.camera_every),
            "subtask_names": [s.name for s in ep.subtasks],
            "subtask_instructions": [s.instruction for s in ep.subtasks],
            "subtask_start_frames": [int(s.start) for s in ep.subtasks],
            "subtask_end_frames": [int(s.end) for s in ep.subtasks],
        })
        self._episodes.append(row)
        self._stats.append(stats)
        return index

    def _frame_columns(self, ep, index, task_index, sub_idx, start) -> dict[str, np.ndarray]:
        t = ep.length
        cols = {
            OBS_STATE: np.asarray(ep.proprio, np.float32).reshape(t, -1),
            OBS_GRIPPER_POS: np.asarray(ep.gripper_pos, np.float32).reshape(t, -1),
            ACTION: np.asarray(ep.actions, np.float32).reshape(t, -1),
        }
        # An episode without separate executed actions (teleop) sent its labels to the robot.
        executed = ep.actions if ep.executed is None else ep.executed
        cols[EXECUTED_ACTION] = np.asarray(executed, np.float32).reshape(t, -1)
        frame = np.arange(t, dtype=np.int64)
        cols.update({
            SUBTASK_INDEX: sub_idx,
            "timestamp": (frame / self.fps).astype(np.float32),
            "frame_index": frame,
            "episode_index": np.full(t, index, np.int64),
            "index": start + frame,
            "task_index": np.full(t, task_index, np.int64),
        })
        return cols

    def _append_frames(self, cols: dict[str, np.ndarray]) -> dict:
        arrays = {k: _fixed_list(v, v.shape[1]) if v.ndim == 2 else pa.array(v) for k, v in cols.items()}
        table = pa.table(arrays)
        if self._data_writer is not None and self._data_bytes + table.nbytes > self.data_mb * 2**20:
            self._data_writer.close()
            self._data_writer = None
            self._data_chunk, self._data_file = _next_file(self._data_chunk, self._data_file, self.chunks_size)
            self._data_bytes = 0
        if self._data_writer is None:
            path = self.root / DATA_PATH.format(chunk_index=self._data_chunk, file_index=self._data_file)
            path.parent.mkdir(parents=True, exist_ok=True)
            self._data_writer = pq.ParquetWriter(path, table.schema, compression="snappy")
        self._data_writer.write_table(table)  # one row group per episode: readers can skip to it
        self._data_bytes += table.nbytes
        start = self._frames
        self._frames += table.num_rows
        return {"data/chunk_index": self._data_chunk, "data/file_index": self._data_file,
                "dataset_from_index": start, "dataset_to_index": self._frames}

    def _append_video(self, track: _VideoTrack, mp4: str, length: int) -> dict:
        size = os.path.getsize(mp4)
        if track.writer is not None and track.bytes + size > self.video_mb * 2**20:
            track.writer.close()
            track.writer = None
            track.chunk, track.file = _next_file(track.chunk, track.file, self.chunks_size)
            track.bytes = 0
        if track.writer is None:
            path = self.root / VIDEO_PATH.format(video_key=track.key, chunk_index=track.chunk, file_index=track.file)
            path.parent.mkdir(parents=True, exist_ok=True)
            track.writer = VideoConcatenator(path, self.fps)
        first, count = track.writer.append(mp4)
        if count != length:
            raise ValueError(f"{mp4} holds {count} frames, the episode {length}")
        track.bytes += size
        return {f"videos/{track.key}/chunk_index": track.chunk, f"videos/{track.key}/file_index": track.file,
                f"videos/{track.key}/from_timestamp": first / self.fps,
                f"videos/{track.key}/to_timestamp": (first + count) / self.fps}

    def close(self) -> Path:
        """Write meta/ and move the dataset to ``out_dir``; returns ``out_dir``."""
        if self._closed:
            return self.out_dir
        try:
            if not self._episodes:
                raise ValueError("a dataset needs at least one episode")
            self._finish_files()
            self._write_meta()
            shutil.rmtree(self._work, ignore_errors=True)
            if self.atomic:
                move_into_place(self.root, self.out_dir, self.overwrite)
        except BaseException:
            self.abort()
            raise
        self._closed = True
        return self.out_dir

    def abort(self) -> None:
        """Discard everything written; ``out_dir`` is left as it was (when atomic)."""
        self._finish_files()
        self._closed = True
        if self.root.exists():
            shutil.rmtree(self.root, ignore_errors=True)

    def _finish_files(self) -> None:
        if self._data_writer is not None:
            self._data_writer.close()
            self._data_writer = None
        for tr in self._tracks.values():
            if tr.writer is not None:
                tr.writer.close()
                tr.writer = None

    def _write_meta(self) -> None:
        _index_parquet(self.root / TASKS_PATH, "task", "task_index", list(self._tasks))
        _index_parquet(self.root / SUBTASKS_PATH, "subtask", "subtask_index", list(self._subtasks))
        episodes = pa.Table.from_pylist(self._episodes)
        path = self.root / EPISODES_PATH.format(chunk_index=0, file_index=0)
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(episodes, path, compression="snappy")
        (self.root / STATS_PATH).write_text(json.dumps(_jsonable(aggregate_stats(self._stats)), indent=2))
        info = {
            "codebase_version": CODEBASE_VERSION,
            "robot_type": self.robot_type,
            "total_episodes": len(self._episodes),
            "total_frames": self._frames,
            "total_tasks": len(self._tasks),
            "chunks_size": self.chunks_size,
            "data_files_size_in_mb": self.data_mb,
            "video_files_size_in_mb": self.video_mb,
            "fps": self.fps,
            "splits": {"train": f"0:{len(self._episodes)}"},
            "data_path": DATA_PATH,
            "video_path": VIDEO_PATH,
            "features": info_features(self.root, self._cameras),
        }
        (self.root / INFO_PATH).write_text(json.dumps(info, indent=4))


def write_dataset(episodes, out_dir: str | Path, *, fps: int = FPS, video: VideoConfig = VideoConfig(),
                  overwrite: bool = False, **writer_args) -> Path:
    """Write ``episodes`` (EpisodeData, or EncodedEpisode) as one LeRobot v3 dataset at ``out_dir``, atomically.
    Episode indices follow the order given. Returns ``out_dir``."""
    with DatasetWriter(out_dir, fps=fps, video=video, overwrite=overwrite, **writer_args) as w:
        for ep in episodes:
            w.add_encoded(ep) if isinstance(ep, EncodedEpisode) else w.add(ep)
    return Path(out_dir)


__all__ = ["DatasetWriter", "EncodedEpisode", "encode_episode", "write_dataset"]

"""Episodes on disk in the LeRobotDataset v3.0 layout (what ``lerobot`` 0.4 reads), written with pyarrow and PyAV.

    <dataset>/
      meta/info.json                              codebase_version "v3.0", fps, features, totals, path templates
      meta/stats.json                             min/max/mean/std/count/q01..q99 per feature (images per channel, 0..1)
      meta/tasks.parquet                          global instruction → task_index (pandas index "task")
      meta/subtasks.parquet                       subtask instruction → subtask_index (pandas index "subtask")
      meta/episodes/chunk-000/file-000.parquet    one row per episode: ranges into data/ and videos/, extras
      data/chunk-000/file-000.parquet             one row per frame
      videos/observation.images.<cam>/chunk-000/file-000.mp4   one stream per camera, episodes back to back

Frame columns: ``observation.state`` (14 float32), ``observation.gripper_pos`` (6: left xyz, right xyz [m], robot
base frame), ``action`` (14, expert labels), ``executed_action`` (14, what the robot was sent; = action when an
episode has none), ``subtask_index`` (-1 outside every subtask), ``timestamp`` [s], ``frame_index``,
``episode_index``, ``index``, ``task_index``.

Episode extras beyond LeRobot's own columns: ``episode_id``, ``task_family``, ``partition``, ``source``, ``seed``,
``success``, and ``subtask_names`` / ``subtask_instructions`` / ``subtask_start_frames`` / ``subtask_end_frames``
(end exclusive; the column names LeRobot's SARM annotations use).

Files roll over to ``file-001`` ... at episode boundaries when they pass ``data_files_size_in_mb`` /
``video_files_size_in_mb`` (LeRobot's defaults, 100 / 200 MB), and to ``chunk-001`` after ``chunks_size`` files.

A dataset is written into a hidden sibling directory and renamed into place when complete, so an interrupted write
never leaves a half-written dataset at ``out_dir``.
"""

from __future__ import annotations

import json
import os
import shutil
import uuid
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from backend.library.lerobot_video import VideoConcatenator, VideoConfig, decode_frames, encode_frames, video_info
from backend.library.schema import FPS, EpisodeData, SubtaskSpan

CODEBASE_VERSION = "v3.0"
INFO_PATH = "meta/info.json"
STATS_PATH = "meta/stats.json"
TASKS_PATH = "meta/tasks.parquet"
SUBTASKS_PATH = "meta/subtasks.parquet"
EPISODES_DIR = "meta/episodes"
CHUNK_FILE_PATTERN = "chunk-{chunk_index:03d}/file-{file_index:03d}"
EPISODES_PATH = EPISODES_DIR + "/" + CHUNK_FILE_PATTERN + ".parquet"
DATA_PATH = "data/" + CHUNK_FILE_PATTERN + ".parquet"
VIDEO_PATH = "videos/{video_key}/" + CHUNK_FILE_PATTERN + ".mp4"
CHUNKS_SIZE = 1000  # files per chunk folder
DATA_FILE_MB = 100
VIDEO_FILE_MB = 200
ROBOT_TYPE = "aloha2"

# Frame feature keys, spelled once.
OBS_STATE = "observation.state"
OBS_GRIPPER_POS = "observation.gripper_pos"
ACTION = "action"
EXECUTED_ACTION = "executed_action"
SUBTASK_INDEX = "subtask_index"
IMAGE_PREFIX = "observation.images."
DEFAULT_FEATURES = ("timestamp", "frame_index", "episode_index", "index", "task_index")

QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)  # LeRobot's DEFAULT_QUANTILES → stats keys q01 .. q99
MAX_STATS_FRAMES = 100  # image stats from at most this many frames per episode, evenly spaced (LeRobot samples too)


def image_key(camera: str) -> str:
    return IMAGE_PREFIX + camera


def camera_of(key: str) -> str:
    return key.removeprefix(IMAGE_PREFIX)


def _joint_names() -> list[str]:
    from sim.constants import ARM_JOINTS, ARMS

    return [f"{arm}_{j}" for arm in ARMS for j in (*ARM_JOINTS, "gripper")]


def _gripper_pos_names() -> list[str]:
    from sim.constants import ARMS

    return [f"{arm}_{ax}" for arm in ARMS for ax in "xyz"]


# --- statistics -------------------------------------------------------------------------------------------------


def feature_stats(values: np.ndarray) -> dict[str, np.ndarray]:
    """Stats over axis 0 of (T, D) or (T,) values, as LeRobot stores them (a (T,) feature gives shape (1,))."""
    v = np.asarray(values, dtype=np.float64)
    v = v.reshape(len(v), -1)
    out = {"min": v.min(0), "max": v.max(0), "mean": v.mean(0), "std": v.std(0), "count": np.array([len(v)])}
    for q, val in zip(QUANTILES, np.quantile(v, QUANTILES, axis=0)):
        out[f"q{round(q * 100):02d}"] = val
    return out


def image_stats(frames: np.ndarray) -> dict[str, np.ndarray]:
    """Per-channel stats of (T, H, W, 3) uint8 frames in [0, 1], shape (3, 1, 1) like LeRobot's."""
    idx = np.linspace(0, len(frames) - 1, min(len(frames), MAX_STATS_FRAMES)).round().astype(int)
    px = frames[idx].reshape(-1, 3).astype(np.float64) / 255.0
    s = feature_stats(px)
    return {k: v if k == "count" else v.reshape(3, 1, 1) for k, v in s.items()} | {"count": np.array([len(idx)])}


def aggregate_stats(per_episode: list[dict[str, dict[str, np.ndarray]]]) -> dict[str, dict[str, np.ndarray]]:
    """Combine per-episode stats as LeRobot's ``aggregate_stats`` does: exact min/max/mean/std (parallel variance),
    count-weighted quantiles."""
    out = {}
    for key in per_episode[0]:
        st = [e[key] for e in per_episode]
        means = np.stack([s["mean"] for s in st])
        w = np.array([float(s["count"][0]) for s in st]).reshape((len(st),) + (1,) * (means.ndim - 1))
        total = w.sum(0)
        mean = (means * w).sum(0) / total
        var = ((np.stack([s["std"] for s in st]) ** 2 + (means - mean) ** 2) * w).sum(0) / total
        agg = {"min": np.min([s["min"] for s in st], 0), "max": np.max([s["max"] for s in st], 0), "mean": mean,
               "std": np.sqrt(var), "count": np.array([int(w.sum())])}
        for q in [k for k in st[0] if k.startswith("q") and k[1:].isdigit()]:
            agg[q] = (np.stack([s[q] for s in st]) * w).sum(0) / total
        out[key] = agg
    return out


def _jsonable(stats: dict) -> dict:
    return {k: {s: np.asarray(v).tolist() for s, v in d.items()} for k, d in stats.items()}


# --- one episode, encoded ---------------------------------------------------------------------------------------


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
        videos[cam], shapes[cam], stats[cam] = str(path), tuple(frames.shape[1:]), image_stats(frames)
    return EncodedEpisode(replace(ep, images={}), videos, shapes, stats)


# --- writer -----------------------------------------------------------------------------------------------------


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
            "seed": ep.seed, "success": bool(ep.success),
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

    def _features(self) -> dict:
        joints, grip = _joint_names(), _gripper_pos_names()
        feats = {
            OBS_STATE: {"dtype": "float32", "shape": [len(joints)], "names": joints},
            OBS_GRIPPER_POS: {"dtype": "float32", "shape": [len(grip)], "names": grip},
            ACTION: {"dtype": "float32", "shape": [len(joints)], "names": joints},
        }
        feats[EXECUTED_ACTION] = {"dtype": "float32", "shape": [len(joints)], "names": joints}
        feats[SUBTASK_INDEX] = {"dtype": "int64", "shape": [1], "names": None}
        for cam, shape in self._cameras.items():
            path = self.root / VIDEO_PATH.format(video_key=image_key(cam), chunk_index=0, file_index=0)
            feats[image_key(cam)] = {"dtype": "video", "shape": list(shape), "names": ["height", "width", "channels"],
                                     "info": video_info(path)}
        feats["timestamp"] = {"dtype": "float32", "shape": [1], "names": None}
        for k in ("frame_index", "episode_index", "index", "task_index"):
            feats[k] = {"dtype": "int64", "shape": [1], "names": None}
        return feats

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
            "features": self._features(),
        }
        (self.root / INFO_PATH).write_text(json.dumps(info, indent=4))


def partial_dir(dst: Path) -> Path:
    """A hidden sibling of ``dst`` to build it in: ``.<name>.partial-<pid>-<random>``."""
    return dst.parent / f".{dst.name}.partial-{os.getpid()}-{uuid.uuid4().hex[:8]}"


def remove_stale_partials(dst: Path) -> None:
    """Remove what killed writers of ``dst`` left behind (partial dirs whose process no longer runs)."""
    if not dst.parent.is_dir():
        return
    for p in dst.parent.glob(f".{dst.name}.partial-*"):
        try:
            pid = int(p.name.rsplit(".partial-", 1)[1].split("-")[0])
            os.kill(pid, 0)
        except ProcessLookupError:
            shutil.rmtree(p, ignore_errors=True)
        except (ValueError, IndexError, PermissionError):
            continue


def move_into_place(src: Path, dst: Path, overwrite: bool) -> None:
    """Rename a finished directory to ``dst``; an existing ``dst`` (overwrite) is moved aside first, then removed."""
    old = None
    if dst.exists():
        if not overwrite:
            raise FileExistsError(f"{dst} exists; pass overwrite=True to replace it")
        old = dst.parent / f".{dst.name}.old-{os.getpid()}-{uuid.uuid4().hex[:8]}"
        dst.rename(old)
    src.rename(dst)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def write_dataset(episodes, out_dir: str | Path, *, fps: int = FPS, video: VideoConfig = VideoConfig(),
                  overwrite: bool = False, **writer_args) -> Path:
    """Write ``episodes`` (EpisodeData, or EncodedEpisode) as one LeRobot v3 dataset at ``out_dir``, atomically.
    Episode indices follow the order given. Returns ``out_dir``."""
    with DatasetWriter(out_dir, fps=fps, video=video, overwrite=overwrite, **writer_args) as w:
        for ep in episodes:
            w.add_encoded(ep) if isinstance(ep, EncodedEpisode) else w.add(ep)
    return Path(out_dir)


# --- reader -----------------------------------------------------------------------------------------------------


def read_info(dataset_dir: str | Path) -> dict:
    return json.loads((Path(dataset_dir) / INFO_PATH).read_text())


def is_dataset(path: str | Path) -> bool:
    return (Path(path) / INFO_PATH).is_file()


def _episodes_table(dataset_dir: Path, with_stats: bool = False) -> pa.Table:
    paths = sorted((dataset_dir / EPISODES_DIR).glob("chunk-*/file-*.parquet"))
    if not paths:
        raise FileNotFoundError(f"{dataset_dir} holds no {EPISODES_DIR}/*/*.parquet: not a LeRobot v3 dataset")
    tables = []
    for p in paths:
        names = pq.read_schema(p).names
        tables.append(pq.read_table(p, columns=[c for c in names if with_stats or not c.startswith("stats/")]))
    return pa.concat_tables(tables, promote_options="default") if len(tables) > 1 else tables[0]


def list_episodes(dataset_dir: str | Path) -> list[dict]:
    """One dict per episode (episode metadata without the per-episode stats), in episode_index order."""
    rows = _episodes_table(Path(dataset_dir)).to_pylist()
    return sorted(rows, key=lambda r: r["episode_index"])


def read_tasks(dataset_dir: str | Path) -> list[str]:
    """Task strings (global instructions) in task_index order."""
    t = pq.read_table(Path(dataset_dir) / TASKS_PATH).to_pydict()
    return [s for _, s in sorted(zip(t["task_index"], t["task"]))]


def read_episode(dataset_dir: str | Path, episode_index: int, images: bool = True,
                 meta: dict | None = None) -> EpisodeData:
    """Load one episode back, decoding its camera frames (``images=False`` skips the videos).

    ``meta`` (a row of ``list_episodes``) saves re-reading the episode metadata when loading many episodes.
    """
    root = Path(dataset_dir)
    info = read_info(root)
    if meta is None:
        rows = [r for r in list_episodes(root) if r["episode_index"] == episode_index]
        if not rows:
            raise IndexError(f"{root} has no episode {episode_index} ({info['total_episodes']} episodes)")
        meta = rows[0]
    fps = info["fps"]
    data_path = root / info["data_path"].format(chunk_index=meta["data/chunk_index"],
                                                file_index=meta["data/file_index"])
    frames = pq.read_table(data_path, filters=[("episode_index", "=", episode_index)])
    frames = frames.sort_by("frame_index")
    if frames.num_rows != meta["length"]:
        raise ValueError(f"{data_path}: episode {episode_index} has {frames.num_rows} frames, metadata says "
                         f"{meta['length']}")

    def col(key: str) -> np.ndarray:
        c = frames.column(key).combine_chunks()
        if pa.types.is_fixed_size_list(c.type) or pa.types.is_list(c.type):
            return np.asarray(c.flatten().to_numpy(zero_copy_only=False), np.float32).reshape(len(c), -1)
        return c.to_numpy()

    cams = {}
    if images:
        for key, ft in info["features"].items():
            if ft["dtype"] != "video":
                continue
            path = root / info["video_path"].format(video_key=key, chunk_index=meta[f"videos/{key}/chunk_index"],
                                                    file_index=meta[f"videos/{key}/file_index"])
            cams[camera_of(key)] = decode_frames(path, meta[f"videos/{key}/from_timestamp"],
                                                 meta[f"videos/{key}/to_timestamp"], fps)
    subtasks = [SubtaskSpan(n, i, int(s), int(e)) for n, i, s, e in zip(
        meta.get("subtask_names") or [], meta.get("subtask_instructions") or [],
        meta.get("subtask_start_frames") or [], meta.get("subtask_end_frames") or [])]
    return EpisodeData(
        episode_id=meta.get("episode_id") or f"episode-{episode_index:06d}",
        task=meta.get("task_family") or meta["tasks"][0],
        source=meta.get("source") or "expert",
        partition=meta.get("partition") or "library",
        instruction=meta["tasks"][0],
        subtasks=subtasks,
        actions=col(ACTION),
        proprio=col(OBS_STATE),
        gripper_pos=col(OBS_GRIPPER_POS).reshape(meta["length"], 2, 3),
        images=cams,
        executed=col(EXECUTED_ACTION) if EXECUTED_ACTION in frames.column_names else None,
        seed=meta.get("seed"),
        success=bool(meta.get("success", True)),
        fps=fps,
    )


def iter_episodes(dataset_dir: str | Path, images: bool = True):
    """Yield every episode of a dataset in episode_index order."""
    for meta in list_episodes(dataset_dir):
        yield read_episode(dataset_dir, meta["episode_index"], images=images, meta=meta)


def dataset_bytes(dataset_dir: str | Path) -> dict[str, int]:
    """Bytes on disk of a dataset: data parquet, videos, metadata."""
    root = Path(dataset_dir)
    size = lambda sub: sum(p.stat().st_size for p in (root / sub).rglob("*") if p.is_file())  # noqa: E731
    return {"data": size("data"), "videos": size("videos"), "meta": size("meta")}


__all__ = [
    "ACTION", "CODEBASE_VERSION", "DATA_PATH", "DatasetWriter", "EXECUTED_ACTION", "EncodedEpisode", "INFO_PATH",
    "OBS_GRIPPER_POS", "OBS_STATE", "SUBTASK_INDEX", "VIDEO_PATH", "VideoConfig", "aggregate_stats", "camera_of",
    "dataset_bytes", "encode_episode", "feature_stats", "image_key", "image_stats", "is_dataset", "iter_episodes",
    "list_episodes", "move_into_place", "partial_dir", "read_episode", "read_info", "read_tasks",
    "remove_stale_partials", "write_dataset",
]

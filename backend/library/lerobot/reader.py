"""Read a LeRobot v3 dataset back (layout in ``lerobot.layout``): info, tasks, episode metadata, whole episodes."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from backend.library.lerobot.layout import (
    ACTION, EPISODES_DIR, EXECUTED_ACTION, INFO_PATH, OBS_GRIPPER_POS, OBS_STATE, TASKS_PATH, camera_of,
)
from backend.library.lerobot.open_files import OpenFiles
from backend.library.lerobot.video import decode_frames
from backend.library.partitions import LIBRARY
from backend.library.schema import EXPERT, EpisodeData, SubtaskSpan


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


def _open_data_file(path: str) -> tuple[pq.ParquetFile, dict[int, list[int]] | None]:
    """A data file opened once, with the row groups that hold each episode (from the footer's statistics of
    ``episode_index``; our writer puts one episode per row group); None for the map when the statistics are
    missing."""
    pf = pq.ParquetFile(path)
    col = pf.schema_arrow.get_field_index("episode_index")
    groups: dict[int, list[int]] = {}
    for g in range(pf.metadata.num_row_groups):
        st = pf.metadata.row_group(g).column(col).statistics
        if st is None or not st.has_min_max:
            return pf, None
        for e in range(int(st.min), int(st.max) + 1):
            groups.setdefault(e, []).append(g)
    return pf, groups


# data files kept open per process, each used by one thread at a time (the API serves from several)
_data_files: OpenFiles = OpenFiles(_open_data_file, max_open=8)


def _episode_rows(data_path: Path, episode_index: int) -> pa.Table:
    """The rows of one episode: only its row groups are read (the whole file, filtered, when the footer cannot say
    where they are). Reading a 2,400-episode file filtered took ~0.9 s per episode."""
    with _data_files.use(data_path) as (pf, groups):
        table = pf.read() if groups is None else pf.read_row_groups(groups.get(episode_index, []))
    return table.filter(pc.equal(table.column("episode_index"), episode_index))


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
    frames = _episode_rows(data_path, episode_index).sort_by("frame_index")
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
        episode_id=episode_id_of(meta),
        task=meta.get("task_family") or meta["tasks"][0],
        source=meta.get("source") or EXPERT,
        partition=meta.get("partition") or LIBRARY,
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
        camera_every=int(meta.get("camera_every") or 1),
    )


def episode_id_of(meta: dict) -> str:
    """The id ``read_episode`` gives the episode of one ``list_episodes`` row, without reading the episode."""
    return meta.get("episode_id") or f"episode-{int(meta['episode_index']):06d}"


def iter_episodes(dataset_dir: str | Path, images: bool = True):
    """Yield every episode of a dataset in episode_index order."""
    for meta in list_episodes(dataset_dir):
        yield read_episode(dataset_dir, meta["episode_index"], images=images, meta=meta)


def dataset_bytes(dataset_dir: str | Path) -> dict[str, int]:
    """Bytes on disk of a dataset: data parquet, videos, metadata."""
    root = Path(dataset_dir)
    size = lambda sub: sum(p.stat().st_size for p in (root / sub).rglob("*") if p.is_file())  # noqa: E731
    return {"data": size("data"), "videos": size("videos"), "meta": size("meta")}


__all__ = ["dataset_bytes", "episode_id_of", "is_dataset", "iter_episodes", "list_episodes", "read_episode", "read_info", "read_tasks"]

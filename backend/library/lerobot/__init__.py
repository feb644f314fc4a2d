"""Episodes on disk in the LeRobotDataset v3.0 layout (what ``lerobot`` 0.4 reads), written with pyarrow and PyAV.

    write_dataset(episodes, "data/exports/mine")          # EpisodeData → a dataset, renamed into place when complete
    for ep in iter_episodes("data/exports/mine"): ...      # and back (frames decoded with PyAV)

This package's face is this module (import from ``backend.library.lerobot``); each concept lives in its own module:

    layout   the on-disk layout: paths, chunk/file rollover sizes, feature keys, info.json features
    stats    per-feature statistics in LeRobot's format (meta/stats.json and each episode's ``stats/...`` columns):
             min/max/mean/std/count/quantiles that LeRobot tools read; not the min–max bounds our models normalise
             with (those are ``models.normalization``)
    writer   EncodedEpisode / encode_episode, DatasetWriter, write_dataset
    reader   read_info, read_tasks, list_episodes, read_episode, iter_episodes, dataset_bytes
    video    camera streams: encode, concatenate, decode
    remux    lossless export: an episode of a dataset as its own encoded packets (export_episodes, copy_encoded)

Writers build in a hidden sibling directory and rename it into place (``backend.library.atomic_dir``).
"""

from __future__ import annotations

from backend.library.lerobot.layout import (
    ACTION, CODEBASE_VERSION, DATA_PATH, EXECUTED_ACTION, INFO_PATH, NO_SUBTASK, OBS_GRIPPER_POS, OBS_STATE,
    SUBTASK_INDEX, VIDEO_PATH, camera_of, image_key,
)
from backend.library.lerobot.reader import (
    dataset_bytes, episode_id_of, is_dataset, iter_episodes, list_episodes, read_episode, read_info, read_tasks,
)
from backend.library.lerobot.stats import aggregate_stats, feature_stats, image_stats
from backend.library.lerobot.video import VideoConfig
from backend.library.lerobot.writer import DatasetWriter, EncodedEpisode, encode_episode, write_dataset
from backend.library.lerobot.remux import copy_encoded, export_episodes

__all__ = [
    "ACTION", "CODEBASE_VERSION", "DATA_PATH", "DatasetWriter", "EXECUTED_ACTION", "EncodedEpisode", "INFO_PATH",
    "NO_SUBTASK", "copy_encoded", "export_episodes",
    "OBS_GRIPPER_POS", "OBS_STATE", "SUBTASK_INDEX", "VIDEO_PATH", "VideoConfig", "aggregate_stats", "camera_of",
    "dataset_bytes", "encode_episode", "episode_id_of", "feature_stats", "image_key", "image_stats", "is_dataset", "iter_episodes",
    "list_episodes", "read_episode", "read_info", "read_tasks", "write_dataset",
]

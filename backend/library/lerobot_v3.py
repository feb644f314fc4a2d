"""Episodes on disk in the LeRobotDataset v3.0 layout (what ``lerobot`` 0.4 reads), written with pyarrow and PyAV.

The public API, one import for callers; each concept lives in its own module:

    lerobot_layout   the on-disk layout: paths, chunk/file rollover sizes, feature keys, info.json features
    lerobot_stats    per-feature statistics (meta/stats.json and each episode's ``stats/...`` columns)
    lerobot_writer   EncodedEpisode / encode_episode, DatasetWriter, write_dataset
    lerobot_reader   read_info, read_tasks, list_episodes, read_episode, iter_episodes, dataset_bytes
    lerobot_video    camera streams: encode, concatenate, decode
    atomic_dir       build a directory in a hidden sibling and rename it into place when complete
"""

from __future__ import annotations

from backend.library.atomic_dir import move_into_place, partial_dir, remove_stale_partials
from backend.library.lerobot_layout import (
    ACTION, CHUNK_FILE_PATTERN, CHUNKS_SIZE, CODEBASE_VERSION, DATA_FILE_MB, DATA_PATH, DEFAULT_FEATURES,
    EPISODES_DIR, EPISODES_PATH, EXECUTED_ACTION, IMAGE_PREFIX, INFO_PATH, OBS_GRIPPER_POS, OBS_STATE, ROBOT_TYPE,
    STATS_PATH, SUBTASK_INDEX, SUBTASKS_PATH, TASKS_PATH, VIDEO_FILE_MB, VIDEO_PATH, camera_of, image_key,
)
from backend.library.lerobot_reader import (
    dataset_bytes, is_dataset, iter_episodes, list_episodes, read_episode, read_info, read_tasks,
)
from backend.library.lerobot_stats import MAX_STATS_FRAMES, QUANTILES, aggregate_stats, feature_stats, image_stats
from backend.library.lerobot_video import VideoConfig
from backend.library.lerobot_writer import DatasetWriter, EncodedEpisode, encode_episode, write_dataset

__all__ = [
    "ACTION", "CODEBASE_VERSION", "DATA_PATH", "DatasetWriter", "EXECUTED_ACTION", "EncodedEpisode", "INFO_PATH",
    "OBS_GRIPPER_POS", "OBS_STATE", "SUBTASK_INDEX", "VIDEO_PATH", "VideoConfig", "aggregate_stats", "camera_of",
    "dataset_bytes", "encode_episode", "feature_stats", "image_key", "image_stats", "is_dataset", "iter_episodes",
    "list_episodes", "move_into_place", "partial_dir", "read_episode", "read_info", "read_tasks",
    "remove_stale_partials", "write_dataset",
]

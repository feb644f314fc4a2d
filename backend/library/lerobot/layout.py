"""On-disk layout of a LeRobotDataset v3.0 (what ``lerobot`` 0.4 reads): paths, feature keys, info.json features.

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
episode has none), ``subtask_index`` (row of meta/subtasks.parquet; frames outside every subtask point at the
explicit ``NO_SUBTASK`` entry "none", never at -1, which LeRobot's ``subtasks.iloc[-1]`` would read as the last
subtask), ``timestamp`` [s], ``frame_index``,
``episode_index``, ``index``, ``task_index``.

Episode extras beyond LeRobot's own columns: ``episode_id``, ``task_family``, ``partition``, ``source``, ``seed``,
``success``, ``camera_every`` (the cameras refreshed every this many frames, the frames in between repeating
the last image: 1, or 5 for generated episodes, whose cameras run at 10 Hz inside the 50 Hz stream), and ``subtask_names`` / ``subtask_instructions`` / ``subtask_start_frames`` / ``subtask_end_frames``
(end exclusive; the column names LeRobot's SARM annotations use).

Files roll over to ``file-001`` ... at episode boundaries when they pass ``data_files_size_in_mb`` /
``video_files_size_in_mb`` (LeRobot's defaults, 100 / 200 MB), and to ``chunk-001`` after ``chunks_size`` files.
"""

from __future__ import annotations

from pathlib import Path

from backend.library.lerobot.video import video_info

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
NO_SUBTASK = "none"  # the subtask text of frames outside every subtask (meta/subtasks.parquet)
IMAGE_PREFIX = "observation.images."
DEFAULT_FEATURES = ("timestamp", "frame_index", "episode_index", "index", "task_index")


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


def info_features(root: Path, cameras: dict[str, tuple[int, int, int]]) -> dict:
    """The ``features`` of meta/info.json for a dataset at ``root`` whose cameras (camera → (H, W, 3)) are already
    written (each video's codec info is read from its first file)."""
    joints, grip = _joint_names(), _gripper_pos_names()
    feats = {
        OBS_STATE: {"dtype": "float32", "shape": [len(joints)], "names": joints},
        OBS_GRIPPER_POS: {"dtype": "float32", "shape": [len(grip)], "names": grip},
        ACTION: {"dtype": "float32", "shape": [len(joints)], "names": joints},
    }
    feats[EXECUTED_ACTION] = {"dtype": "float32", "shape": [len(joints)], "names": joints}
    feats[SUBTASK_INDEX] = {"dtype": "int64", "shape": [1], "names": None}
    for cam, shape in cameras.items():
        path = root / VIDEO_PATH.format(video_key=image_key(cam), chunk_index=0, file_index=0)
        feats[image_key(cam)] = {"dtype": "video", "shape": list(shape), "names": ["height", "width", "channels"],
                                 "info": video_info(path)}
    feats["timestamp"] = {"dtype": "float32", "shape": [1], "names": None}
    for k in ("frame_index", "episode_index", "index", "task_index"):
        feats[k] = {"dtype": "int64", "shape": [1], "names": None}
    return feats


__all__ = [
    "ACTION", "CHUNKS_SIZE", "CHUNK_FILE_PATTERN", "CODEBASE_VERSION", "DATA_FILE_MB", "DATA_PATH",
    "DEFAULT_FEATURES", "EPISODES_DIR", "EPISODES_PATH", "EXECUTED_ACTION", "IMAGE_PREFIX", "INFO_PATH", "NO_SUBTASK",
    "OBS_GRIPPER_POS", "OBS_STATE", "ROBOT_TYPE", "STATS_PATH", "SUBTASKS_PATH", "SUBTASK_INDEX", "TASKS_PATH",
    "VIDEO_FILE_MB", "VIDEO_PATH", "camera_of", "image_key", "info_features",
]

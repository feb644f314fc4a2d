"""Frames of episodes the library keeps itself (e.g. teleoperated ones added through the API), so they can be exported.

One compressed ``.npz`` per episode under ``<library>/frames/`` (lossless; arrays as in ``EpisodeData``, metadata as a
JSON string). Episodes that already live in a LeRobot v3 dataset are not copied: the library stores a pointer
(dataset path + episode index) and reads them back with ``backend.library.lerobot``.
"""

from __future__ import annotations

import json
import os
import zipfile
from pathlib import Path

import numpy as np

from backend.library.schema import EpisodeData, SubtaskSpan

NPZ = "npz"
LEROBOT = "lerobot_v3"
_IMG = "images__"


def frames_name(episode_id: str) -> str:
    return f"{episode_id}.npz"


def save_npz(ep: EpisodeData, path: Path) -> None:
    """Write atomically (temp file + rename): a reader never sees half a file."""
    meta = {
        "episode_id": ep.episode_id, "task": ep.task, "source": ep.source, "partition": ep.partition,
        "instruction": ep.instruction, "seed": ep.seed, "success": ep.success, "fps": ep.fps,
        "camera_every": ep.camera_every,
        "subtasks": [vars(s) for s in ep.subtasks],
    }
    arrays = {"actions": ep.actions, "proprio": ep.proprio, "gripper_pos": ep.gripper_pos}
    if ep.executed is not None:
        arrays["executed"] = ep.executed
    arrays.update({_IMG + k: v for k, v in ep.images.items()})
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        # an .npz (np.load reads it) deflated at level 1: ~4x faster to write than np.savez_compressed, ~20% larger
        with zipfile.ZipFile(f, "w", zipfile.ZIP_DEFLATED, compresslevel=1) as z:
            for key, arr in {"meta": np.array(json.dumps(meta)), **arrays}.items():
                with z.open(key + ".npy", "w", force_zip64=True) as member:
                    np.lib.format.write_array(member, np.asarray(arr), allow_pickle=False)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def load_npz(path: Path) -> EpisodeData:
    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(str(z["meta"]))
        images = {k[len(_IMG):]: z[k] for k in z.files if k.startswith(_IMG)}
        return EpisodeData(
            episode_id=meta["episode_id"], task=meta["task"], source=meta["source"], partition=meta["partition"],
            instruction=meta["instruction"], subtasks=[SubtaskSpan(**s) for s in meta["subtasks"]],
            actions=z["actions"], proprio=z["proprio"], gripper_pos=z["gripper_pos"], images=images,
            executed=z["executed"] if "executed" in z.files else None, seed=meta["seed"], success=meta["success"],
            fps=meta["fps"], camera_every=meta.get("camera_every", 1),
        )


def load(data_dir: Path, dataset_path: str, dataset_format: str, episode_index: int | None) -> EpisodeData:
    """Read an episode back from where the library's pointer says it lives (paths relative to ``data_dir``)."""
    path = Path(dataset_path)
    if not path.is_absolute():
        path = data_dir / path
    if dataset_format == NPZ:
        return load_npz(path)
    if dataset_format == LEROBOT:
        from backend.library import lerobot

        return lerobot.read_episode(path, episode_index or 0)
    raise ValueError(f"unknown dataset format {dataset_format!r}")

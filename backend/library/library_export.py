"""Export library episodes as one LeRobot v3 dataset (``Library.export_lerobot`` calls this).

    path, ids = export_lerobot(lib, "exports/grasp", partition="library")

Video already stored as LeRobot v3 H.264 is copied packet for packet (``lerobot.copy_encoded``), not decoded and
re-encoded; an episode kept as raw frames (npz) is encoded by the writer. Nothing is written before every chosen
episode is checked, and the writer renames the dataset into place only at the end.
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

from backend.library import episode_files, lerobot
from backend.library.errors import NotFound
from backend.library.table_schema import rows_to_spans


def export_lerobot(lib, out_dir: str | Path, *, episode_ids: list[str] | None = None, partition: str | None = None,
                   task: str | None = None, overwrite: bool = False) -> tuple[Path, list[str]]:
    """Write the chosen episodes of ``lib`` (default: all, or those of ``partition`` / ``task``) to ``out_dir``."""
    if episode_ids is None:
        rows, _ = lib.list_episodes(partition=partition, task=task, limit=1 << 31)
        episode_ids = [r["episode_id"] for r in rows]
    if not episode_ids:
        raise NotFound("no episodes to export")
    for e in episode_ids:
        row = lib.get_episode(e)  # fail before writing anything
        if not row["dataset_path"]:
            raise NotFound(f"episode {e!r}: its frames were not kept")
    out_dir = Path(out_dir)
    # a generator: one episode in memory at a time
    lerobot.write_dataset(_episodes(lib, episode_ids), out_dir, overwrite=overwrite)
    return out_dir, episode_ids


def _episodes(lib, episode_ids: list[str]):
    """What ``export_lerobot`` writes: an episode kept in a LeRobot v3 dataset as its own encoded packets (no
    re-encode, when its stream allows: ``lerobot.remux``), one kept as raw frames (npz) to be encoded."""
    with tempfile.TemporaryDirectory(prefix="icivla-export-") as tmp:
        for i, e in enumerate(episode_ids):
            row = lib.get_episode(e)
            enc = None
            if row["dataset_format"] == episode_files.LEROBOT:
                path = Path(row["dataset_path"])
                work = Path(tmp) / f"ep-{i:06d}"
                enc = lerobot.copy_encoded(path if path.is_absolute() else lib.data_dir / path,
                                           row["episode_index"] or 0, work)
            if enc is None:
                yield lib.load_episode(e)
                continue
            # the library's labels win (they may have been relabelled since the frames were written)
            ep = enc.episode
            ep.episode_id, ep.instruction, ep.subtasks = row["episode_id"], row["instruction"], rows_to_spans(
                row["subtasks"])
            yield enc
            shutil.rmtree(work, ignore_errors=True)


__all__ = ["export_lerobot"]

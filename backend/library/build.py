"""Fill the library from generated episodes: fit the training split's statistics, then add the library partition.

    stats = fit_training_stats(episodes_dir)          # policy_train only: no other partition informs normalisation
    install_stats(library.data_dir, *stats)
    build_library(library, episodes_dir)               # every episode of the library partition, atomically each

Without generated data the library falls back to shipped statistics (``defaults/``), fitted on expert episodes of
the policy-train seed range, so the workbench can cut teleoperated demos into micro-demos from the first start.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Callable

from backend.library.lerobot import episode_id_of, iter_episodes, list_episodes, read_episode
from backend.library.config import NORM_STATS_FILE, WORKSPACE_FILE, library_root
from backend.library.partitions import LIBRARY, POLICY_TRAIN
from models.normalization import NormStats, WorkspaceBounds

DEFAULTS_DIR = Path(__file__).parent / "defaults"


def fit_training_stats(episodes_dir: str | Path) -> tuple[NormStats, WorkspaceBounds]:
    """Min–max action/proprio statistics and gripper workspace bounds of the policy-train partition."""
    part = Path(episodes_dir) / POLICY_TRAIN
    if not (part / "meta" / "info.json").is_file():
        raise FileNotFoundError(f"no {POLICY_TRAIN} dataset under {episodes_dir} (run `icivla data generate`)")
    eps = list(iter_episodes(part, images=False))
    meta = {"fitted_on": str(part), "partition": POLICY_TRAIN, "episodes": len(eps)}
    stats = NormStats.fit([e.actions for e in eps], [e.proprio for e in eps], meta)
    bounds = WorkspaceBounds.fit([e.gripper_pos for e in eps], meta=meta)
    return stats, bounds


def install_stats(data_dir: str | Path, stats: NormStats, bounds: WorkspaceBounds, overwrite: bool = False) -> Path:
    """Write the statistics the library cuts micro-demos with. Refuses to replace existing ones unless asked:
    micro-demos already in the library were normalised with them."""
    root = library_root(data_dir)
    root.mkdir(parents=True, exist_ok=True)
    if not overwrite and (root / NORM_STATS_FILE).exists():
        raise FileExistsError(f"{root / NORM_STATS_FILE} exists; pass overwrite=True to replace it")
    stats.save(root / NORM_STATS_FILE)
    bounds.save(root / WORKSPACE_FILE)
    return root


def ensure_stats(data_dir: str | Path) -> bool:
    """Install the shipped default statistics if the library has none yet. Returns True if it installed them."""
    root = library_root(data_dir)
    if (root / NORM_STATS_FILE).exists() and (root / WORKSPACE_FILE).exists():
        return False
    root.mkdir(parents=True, exist_ok=True)
    for name in (NORM_STATS_FILE, WORKSPACE_FILE):
        tmp = root / f".{name}.tmp"
        shutil.copyfile(DEFAULTS_DIR / name, tmp)
        tmp.replace(root / name)
    return True


def build_library(library, episodes_dir: str | Path, partition: str = LIBRARY,
                  progress: Callable[[int, int], None] | None = None, dataset_path: str | None = None) -> dict:
    """Add every episode of ``partition`` (default: the library partition) not yet in ``library``.

    ``dataset_path``: the pointer to the partition the library stores with each episode (relative to the library's
    data dir, or absolute); None: relative to the data dir when the partition lies under it, else absolute (a path
    relative to the working directory would resolve against the data dir later, and miss)."""
    part = Path(episodes_dir) / partition
    if partition != LIBRARY:
        raise ValueError(f"only the library partition goes into the library, not {partition!r}")
    if dataset_path is None:
        dataset_path = _pointer(part, Path(library.data_dir))
    metas = list_episodes(part)
    added = demos = 0
    for i, meta in enumerate(metas):
        if not library.has_episode(episode_id_of(meta)):  # a rerun adds only what is missing, decoding nothing else
            ep = read_episode(part, meta["episode_index"], images=True, meta=meta)
            res = library.add_episode(ep, dataset_path=dataset_path, episode_index=meta["episode_index"])
            added += 1
            demos += res.n_demos
        if progress:
            progress(i + 1, len(metas))
    return {"episodes_added": added, "micro_demos_added": demos, "episodes_in_partition": len(metas)}


def _pointer(part: Path, data_dir: Path) -> str:
    """``part`` relative to ``data_dir`` if it lies under it, else absolute."""
    part = part.resolve()
    try:
        return str(part.relative_to(data_dir.resolve()))
    except ValueError:
        return str(part)

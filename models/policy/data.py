"""Training data: micro-demo windows decoded once into arrays (optionally memory-mapped), so an epoch never decodes
JPEG or video again.

    demos = Library(LibraryConfig(data_dir)).demos(partition="library")           # the retrieval pool
    demos = demos_from_episodes(episodes_dir, "policy_train", data_dir)            # windows of a generated partition
    cache = WindowCache.from_demos(demos, cfg)                                     # decode + resize every image once
    # the same in bounded memory, over processes: models/policy/cache_build.py (episodes_cache)
    cache.save(dir); cache = WindowCache.load(dir)                                 # images come back memory-mapped
    window = cache.window(i)                                                       # a prompt.Window

Policy-train and validation episodes are not added to the product library (``backend.library.build`` keeps only
the library partition there); their windows are cut with the same ``MicroDemoBuilder`` and the library's
statistics, straight from the generated LeRobot datasets.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

from models.policy.configuration_policy import PolicyConfig
from models.policy.modeling_vision import prepare_image
from models.policy.prompt import Window

_TEXT_COLUMNS = ("demo_id", "episode_id", "task", "partition", "global_instruction", "subtask_name",
                 "subtask_instruction")


def _get(d, key):
    return d[key] if isinstance(d, dict) else getattr(d, key)


def demo_images(demo, cfg: PolicyConfig) -> dict[str, np.ndarray]:
    """A micro-demo's (MicroDemo or ``Library.get_demo(images=True)`` dict) images at the tower's sizes."""
    from backend.library.images import decode_image as decode_jpeg

    imgs = (demo.get("images") if isinstance(demo, dict) else getattr(demo, "images", None)) or {}
    out = {}
    for cam in cfg.cameras:
        if cam not in imgs:
            raise ValueError(f"micro-demo {_get(demo, 'demo_id')!r} has no {cam!r} image (has {sorted(imgs)}); "
                             "read it with images=True")
        im = imgs[cam]
        out[cam] = prepare_image(decode_jpeg(im) if isinstance(im, (bytes, bytearray)) else im,
                                 cfg.image_sizes[cam])
    return out


@dataclass
class WindowCache:
    """N windows as columns. ``images[cam]``: (N, h, w, 3) uint8 at the tower's size; ``actions``: (N, k_lib, 14)."""

    text: dict[str, list[str]]
    subtask_index: np.ndarray  # (N,) int
    phase: np.ndarray  # (N,) float32
    proprio: np.ndarray  # (N, 14) float32
    actions: np.ndarray  # (N, k_lib, 14) float32
    images: dict[str, np.ndarray]
    meta: dict
    last_action: np.ndarray | None = None  # (N, 14) the action sent before each window (None: not recorded)
    goal: np.ndarray | None = None  # (N, 2, 3) both grippers' positions at the end of the window's subtask [m]

    def __len__(self) -> int:
        return len(self.phase)

    def __getattr__(self, name):  # cache.task[i], cache.episode_id[i], ...
        text = self.__dict__.get("text")
        if text is not None and name in text:
            return text[name]
        raise AttributeError(name)

    @classmethod
    def from_demos(cls, demos: Iterable, cfg: PolicyConfig, meta: dict | None = None,
                   progress: Callable[[int], None] | None = None) -> "WindowCache":
        text = {c: [] for c in _TEXT_COLUMNS}
        sub, phase, proprio, actions, last, goal = [], [], [], [], [], []
        images = {cam: [] for cam in cfg.cameras}
        for i, d in enumerate(demos):
            for c in _TEXT_COLUMNS:
                text[c].append(str(_get(d, c)))
            sub.append(int(_get(d, "subtask_index")))
            phase.append(float(_get(d, "phase")))
            proprio.append(np.asarray(_get(d, "proprio"), np.float32))
            actions.append(np.asarray(_get(d, "actions"), np.float32))
            la = d.get("last_action") if isinstance(d, dict) else getattr(d, "last_action", None)
            last.append(np.full(proprio[-1].shape, np.nan, np.float32) if la is None else np.asarray(la, np.float32))
            g = d.get("goal") if isinstance(d, dict) else getattr(d, "goal", None)
            goal.append(np.full((2, 3), np.nan, np.float32) if g is None else np.asarray(g, np.float32).reshape(2, 3))
            for cam, im in demo_images(d, cfg).items():
                images[cam].append(im)
            if progress:
                progress(i + 1)
        if not sub:
            raise ValueError("no micro-demos to cache")
        k_lib = {a.shape for a in actions}
        if len(k_lib) != 1:
            raise ValueError(f"micro-demos hold chunks of different shapes {sorted(k_lib)}")
        if actions[0].shape[0] < cfg.text.chunk_len:
            raise ValueError(f"micro-demos hold {actions[0].shape[0]}-step chunks; the policy needs "
                             f"{cfg.text.chunk_len}")
        m = {"cameras": list(cfg.cameras), "image_sizes": {c: list(cfg.image_sizes[c]) for c in cfg.cameras},
             **(meta or {})}
        last_a, goal_a = np.stack(last), np.stack(goal)
        return cls(text, np.asarray(sub, np.int32), np.asarray(phase, np.float32), np.stack(proprio),
                   np.stack(actions), {cam: np.stack(v) for cam, v in images.items()}, m,
                   None if np.isnan(last_a).all() else last_a, None if np.isnan(goal_a).all() else goal_a)

    # ------------------------------------------------------------------ files
    def save(self, path) -> Path:
        """A directory of .npy arrays + meta.json, written beside ``path`` and renamed into place."""
        path = Path(path)
        tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
        for name in ("subtask_index", "phase", "proprio", "actions"):
            np.save(tmp / f"{name}.npy", getattr(self, name))
        for name in ("last_action", "goal"):
            if getattr(self, name) is not None:
                np.save(tmp / f"{name}.npy", getattr(self, name))
        for cam, arr in self.images.items():
            np.save(tmp / f"img_{cam}.npy", arr)
        (tmp / "meta.json").write_text(json.dumps({"text": self.text, "meta": self.meta, "n": len(self)}) + "\n")
        if path.exists():
            shutil.rmtree(path)
        tmp.rename(path)
        return path

    @classmethod
    def load(cls, path, mmap: bool = True) -> "WindowCache":
        path = Path(path)
        if not (path / "meta.json").is_file():
            raise FileNotFoundError(f"{path}: not a window cache (no meta.json)")
        j = json.loads((path / "meta.json").read_text())
        mode = "r" if mmap else None
        arr = {n: np.load(path / f"{n}.npy", mmap_mode=mode) for n in ("subtask_index", "phase", "proprio", "actions")}
        images = {cam: np.load(path / f"img_{cam}.npy", mmap_mode=mode) for cam in j["meta"]["cameras"]}
        opt = {n: np.load(path / f"{n}.npy", mmap_mode=mode) if (path / f"{n}.npy").is_file() else None
               for n in ("last_action", "goal")}
        return cls(j["text"], arr["subtask_index"], arr["phase"], arr["proprio"], arr["actions"], images, j["meta"],
                   opt["last_action"], opt["goal"])

    def check_fits(self, cfg: PolicyConfig) -> None:
        for cam in cfg.cameras:
            if cam not in self.images:
                raise ValueError(f"window cache has no {cam!r} images (has {sorted(self.images)})")
            h, w = self.images[cam].shape[1:3]
            if (w, h) != tuple(cfg.image_sizes[cam]):
                raise ValueError(f"window cache {cam!r} images are {w}x{h}, the policy reads "
                                 f"{cfg.image_sizes[cam][0]}x{cfg.image_sizes[cam][1]}; rebuild the cache")
        if cfg.goal_tokens and self.goal is None and self.meta.get("source") != "library":
            raise ValueError("this window cache has no goal column, which the policy writes: rebuild it from the "
                             "episodes (delete it, or train with --episodes)")
        if cfg.use_last_action and self.last_action is None and self.meta.get("source") != "library":
            raise ValueError("this window cache has no last_action column, which the policy reads: rebuild it "
                             "from the episodes (delete it, or train with --episodes)")
        if self.actions.shape[1] < cfg.text.chunk_len:
            raise ValueError(f"window cache chunks have {self.actions.shape[1]} steps, the policy needs "
                             f"{cfg.text.chunk_len}")

    # ------------------------------------------------------------------ views
    def window(self, i: int, proprio_noise: float = 0.0, rng: np.random.Generator | None = None) -> Window:
        proprio = true = np.array(self.proprio[i], np.float64)
        if proprio_noise > 0 and rng is not None:
            from sim.constants import GRIPPER_DIMS

            std = np.full(proprio.shape, proprio_noise)
            std[list(GRIPPER_DIMS)] = proprio_noise / 4
            proprio = proprio + rng.normal(0.0, std)
        last = None
        if self.last_action is not None and np.all(np.isfinite(self.last_action[i])):
            last = np.array(self.last_action[i], np.float64)
        goal = None
        if self.goal is not None and np.all(np.isfinite(self.goal[i])):
            goal = np.array(self.goal[i], np.float64)
        return Window(self.subtask_instruction[i], proprio, {c: self.images[c][i] for c in self.images},
                      np.asarray(self.actions[i]), origin=true, last_action=last, goal=goal)

    def instructions(self) -> list[str]:
        return sorted(set(self.global_instruction) | set(self.subtask_instruction))

    @classmethod
    def concat(cls, parts: list["WindowCache"]) -> "WindowCache":
        """The windows of ``parts`` one after the other (same cameras and columns; the first part's meta)."""
        if not parts:
            raise ValueError("nothing to concatenate")

        def opt(name):  # an optional column: a part without it (None) contributes NaN rows, as from_demos writes
            cols = [getattr(p, name) for p in parts]
            ref = next((c for c in cols if c is not None), None)
            if ref is None:
                return None
            return np.concatenate([np.full((len(p),) + ref.shape[1:], np.nan, np.float32) if c is None
                                   else np.asarray(c) for p, c in zip(parts, cols)])

        return cls({c: [x for p in parts for x in p.text[c]] for c in parts[0].text},
                   np.concatenate([p.subtask_index for p in parts]), np.concatenate([p.phase for p in parts]),
                   np.concatenate([p.proprio for p in parts]), np.concatenate([p.actions for p in parts]),
                   {c: np.concatenate([p.images[c] for p in parts]) for c in parts[0].images}, dict(parts[0].meta),
                   opt("last_action"), opt("goal"))

    def subset(self, idx) -> "WindowCache":
        idx = np.asarray(idx, np.int64)
        return WindowCache({c: [v[i] for i in idx] for c, v in self.text.items()}, self.subtask_index[idx],
                           self.phase[idx], self.proprio[idx], self.actions[idx],
                           {c: v[idx] for c, v in self.images.items()}, dict(self.meta),
                           None if self.last_action is None else self.last_action[idx],
                           None if self.goal is None else self.goal[idx])


def demos_from_episodes(episodes_dir, partition: str, data_dir, stride: int | None = None,
                        episodes: slice | None = None, on_episode: Callable[[], None] | None = None):
    """Micro-demos of every episode of a generated partition (``icivla data generate`` output), cut with the
    library's statistics (``<data_dir>/library/norm_stats.json`` and ``workspace.json``). A generator.
    ``episodes``: only this slice of the partition's episodes (in episode order); ``on_episode``: called after each
    episode's demos."""
    from backend.library.lerobot.reader import list_episodes, read_episode
    from backend.library.microdemo import MicroDemoBuilder, MicroDemoConfig
    from backend.library import NORM_STATS_FILE, WORKSPACE_FILE
    from models.normalization import WorkspaceBounds
    from models.normalization import NormStats

    root = Path(data_dir) / "library"
    for f in (NORM_STATS_FILE, WORKSPACE_FILE):
        if not (root / f).is_file():
            raise FileNotFoundError(f"{root / f} missing: run `icivla library build --episodes {episodes_dir}` first")
    part = Path(episodes_dir) / partition
    if not (part / "meta" / "info.json").is_file():
        raise FileNotFoundError(f"no {partition} dataset under {episodes_dir}")
    mcfg = MicroDemoConfig() if stride is None else MicroDemoConfig(stride=stride)
    builder = MicroDemoBuilder(mcfg, NormStats.load(root / NORM_STATS_FILE), WorkspaceBounds.load(root / WORKSPACE_FILE))
    metas = list_episodes(part)
    for meta in metas[episodes] if episodes is not None else metas:
        ep = read_episode(part, meta["episode_index"], images=True, meta=meta)
        yield from with_last_actions(ep, builder.from_episode(ep))
        if on_episode is not None:
            on_episode()


def with_last_actions(ep, demos):
    """``demos`` of episode ``ep``, each given ``last_action``: the action sent before its window (the label stands
    in for DART's noisy executed action when that is not stored; frame 0: None, nothing sent yet, which the prompt
    reads as the rest command), and ``goal``: both grippers' positions (2, 3) at the last frame of its subtask."""
    for demo in demos:
        sent = ep.executed if getattr(ep, "executed", None) is not None else ep.actions
        demo.last_action = np.asarray(sent[demo.start - 1]) if demo.start > 0 else None
        end = ep.subtasks[demo.subtask_index].end
        demo.goal = np.asarray(ep.gripper_pos[min(end, len(ep.gripper_pos)) - 1], np.float64).reshape(2, 3)
        yield demo


def cache_key(*parts) -> str:
    return hashlib.sha1(json.dumps(parts, sort_keys=True, default=str).encode()).hexdigest()[:12]


def cached(path: Path, make: Callable[[], WindowCache]) -> WindowCache:
    """Load the cache at ``path`` or build it with ``make()`` and save it there first (a ``make`` that wrote it to
    ``path`` itself, e.g. ``episodes_cache(..., out=path)``, is not saved twice)."""
    path = Path(path)
    if (path / "meta.json").is_file():
        return WindowCache.load(path)
    cache = make()
    if not (path / "meta.json").is_file():
        cache.save(path)
    return WindowCache.load(path)


__all__ = ["WindowCache", "cache_key", "cached", "demo_images", "demos_from_episodes"]

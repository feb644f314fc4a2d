"""The work directory of one ``data generate`` run: what lets an interrupted run resume where it stopped.

    <parent of out>/.<out name>.generate/
        config.json                          the GenerateConfig the run started with; a rerun must match it
        lock                                 flock-ed by the running process (released when it dies, even by kill -9)
        episodes/<task>-<seed>/              one finished episode: meta.json, arrays.npz, <camera>.mp4
        episodes/<task>-<seed>.failed.json   a seed whose expert failed (deterministic: never retried)
        episodes/.tmp-<task>-<seed>-<id>/    an episode in flight when a run stopped; removed on the next start

An episode is built in its ``.tmp-`` directory and renamed into place complete, so it is whole or absent; a failure
record is written to a temporary file and renamed the same way. Once every partition is written to ``out`` the work
directory is removed.
"""

from __future__ import annotations

import fcntl
import json
import os
import shutil
import uuid
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from backend.library.lerobot import EncodedEpisode
from backend.library.schema import EpisodeData, SubtaskSpan

CONFIG = "config.json"
EPISODES = "episodes"
FAILED_SUFFIX = ".failed.json"
_TMP = ".tmp-"


class ConfigMismatchError(ValueError):
    """The unfinished run in the work directory was started with another configuration."""


class RunLockedError(RuntimeError):
    """Another process is generating into the same output directory."""


def _normal(d: dict) -> dict:
    return json.loads(json.dumps(d, sort_keys=True))


def _write_json_atomic(path: Path, obj) -> None:
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex[:8]}.tmp")
    tmp.write_text(json.dumps(obj, indent=1))
    os.replace(tmp, path)


def episode_key(task: str, seed: int) -> str:
    return f"{task}-{seed:06d}"


class WorkDir:
    """The resumable state of generating into ``out`` (see the module docstring)."""

    def __init__(self, out: str | Path):
        out = Path(out)
        self.path = out.parent / f".{out.name}.generate"
        self.episodes = self.path / EPISODES
        self._lock_fd: int | None = None

    def exists(self) -> bool:
        return (self.path / CONFIG).is_file()

    def started_with(self) -> dict | None:
        return json.loads((self.path / CONFIG).read_text()) if self.exists() else None

    def matches(self, config: dict) -> bool:
        """Whether the unfinished run here was started with ``config`` (a GenerateConfig's ``to_dict()``)."""
        return self.started_with() == _normal(config)

    @contextmanager
    def session(self, config: dict, restart: bool = False):
        """Lock the work directory for this process, check or record ``config``, drop in-flight leftovers.

        Raises RunLockedError if another process holds it, ConfigMismatchError if an unfinished run of another
        config is there (``restart=True`` discards it instead).
        """
        self.path.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path / "lock", os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise RunLockedError(f"another `data generate` is writing into {self.path} (it holds {self.path}/lock)")
        self._lock_fd = fd
        try:
            self._check_config(_normal(config), restart)
            self.episodes.mkdir(exist_ok=True)
            for p in self.episodes.glob(_TMP + "*"):
                shutil.rmtree(p, ignore_errors=True) if p.is_dir() else p.unlink(missing_ok=True)
            for p in self.episodes.glob(".*.tmp"):
                p.unlink(missing_ok=True)
            yield self
        finally:
            os.close(fd)  # releases the flock
            self._lock_fd = None

    def _check_config(self, config: dict, restart: bool) -> None:
        old = self.started_with()
        if old is not None and old != config:
            if not restart:
                diff = sorted(k for k in set(old) | set(config) if old.get(k) != config.get(k))
                n = len(self.finished())
                raise ConfigMismatchError(
                    f"{self.path} holds an unfinished run of another config (differs in {', '.join(diff)}; "
                    f"{n} seeds recorded). Rerun with the same config to resume it, or restart to discard it.")
            for p in self.path.iterdir():
                if p.name != "lock":
                    shutil.rmtree(p) if p.is_dir() else p.unlink()
            old = None
        if old is None:
            _write_json_atomic(self.path / CONFIG, config)

    # --- episodes -------------------------------------------------------------------------------------------

    def tmp_dir(self, task: str, seed: int) -> Path:
        return self.episodes / f"{_TMP}{episode_key(task, seed)}-{uuid.uuid4().hex[:8]}"

    def finished(self) -> dict[tuple[str, int], str | None]:
        """(task, seed) → None for a recorded episode, the failure reason for a failed seed."""
        out: dict[tuple[str, int], str | None] = {}
        if not self.episodes.is_dir():
            return out
        for p in self.episodes.iterdir():
            if p.name.startswith("."):
                continue
            if p.name.endswith(FAILED_SUFFIX):
                rec = json.loads(p.read_text())
                out[(rec["task"], rec["seed"])] = rec["failure"]
            elif p.is_dir():
                task, seed = p.name.rsplit("-", 1)
                out[(task, int(seed))] = None
        return out

    def commit_success(self, enc: EncodedEpisode, tmp: Path, record: dict) -> None:
        """Move episode ``enc`` (its mp4s in or outside ``tmp``) into place as one directory; ``record`` holds
        how it was recorded (steps, seconds, noise) and is kept in meta.json."""
        ep = enc.episode
        tmp.mkdir(parents=True, exist_ok=True)
        videos = {}
        for cam, src in enc.videos.items():
            dst = tmp / f"{cam}.mp4"
            if Path(src).resolve() != dst.resolve():
                shutil.copyfile(src, dst)
            videos[cam] = dst.name
        arrays = {"actions": ep.actions, "proprio": ep.proprio, "gripper_pos": ep.gripper_pos}
        if ep.executed is not None:
            arrays["executed"] = ep.executed
        np.savez(tmp / "arrays.npz", **arrays)
        meta = {
            "episode_id": ep.episode_id, "task": ep.task, "source": ep.source, "partition": ep.partition,
            "instruction": ep.instruction, "subtasks": [vars(s) for s in ep.subtasks], "seed": ep.seed,
            "success": ep.success, "fps": ep.fps, "camera_every": ep.camera_every, "length": ep.length,
            "videos": videos, "image_shapes": {k: list(v) for k, v in enc.image_shapes.items()},
            "image_stats": {c: {k: np.asarray(v).tolist() for k, v in s.items()} for c, s in enc.image_stats.items()},
            "record": record,
        }
        (tmp / "meta.json").write_text(json.dumps(meta))
        final = self.episodes / episode_key(ep.task, ep.seed)
        if final.exists():  # recorded twice (a stray worker of a killed run): the content is the same
            shutil.rmtree(tmp, ignore_errors=True)
            return
        os.rename(tmp, final)

    def commit_failure(self, task: str, seed: int, failure: str, record: dict) -> None:
        _write_json_atomic(self.episodes / (episode_key(task, seed) + FAILED_SUFFIX),
                           {"task": task, "seed": seed, "failure": failure, "record": record})

    def load(self, task: str, seed: int) -> tuple[EncodedEpisode, dict]:
        """A finished episode as an EncodedEpisode (its mp4s stay here) and how it was recorded."""
        d = self.episodes / episode_key(task, seed)
        meta = json.loads((d / "meta.json").read_text())
        with np.load(d / "arrays.npz") as z:
            arrays = {k: z[k] for k in z.files}
        ep = EpisodeData(
            episode_id=meta["episode_id"], task=meta["task"], source=meta["source"], partition=meta["partition"],
            instruction=meta["instruction"], subtasks=[SubtaskSpan(**s) for s in meta["subtasks"]],
            actions=arrays["actions"], proprio=arrays["proprio"], gripper_pos=arrays["gripper_pos"], images={},
            executed=arrays.get("executed"), seed=meta["seed"], success=meta["success"], fps=meta["fps"],
            camera_every=meta["camera_every"])
        enc = EncodedEpisode(
            ep, {c: str(d / name) for c, name in meta["videos"].items()},
            {c: tuple(s) for c, s in meta["image_shapes"].items()},
            {c: {k: np.asarray(v) for k, v in s.items()} for c, s in meta["image_stats"].items()})
        return enc, meta["record"]

    def remove(self) -> None:
        shutil.rmtree(self.path, ignore_errors=True)


__all__ = ["ConfigMismatchError", "RunLockedError", "WorkDir", "episode_key"]

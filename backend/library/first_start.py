"""The default library a fresh workbench builds on its first start, so nearest-neighbour replay and the Retrieval
panel have micro-demos to work with before anyone has generated data.

    summary = ensure_default_library("data")          # None: the library already holds micro-demos
    summary = ensure_default_library("data", DefaultLibraryConfig(tasks=("SingleArmGrasp",), episodes_per_task=2))

What it does, when ``<data dir>/library`` holds no episode (``needs_default_library``):

1. records ``episodes_per_task`` scripted-expert episodes of the library partition for every task family into
   ``<data dir>/episodes/default`` (``generate.generate``: resumable, that directory appears only complete; an
   existing complete one is used as it is);
2. builds the library from them in a hidden staging data dir, ``<data dir>/.default-library.partial/library``, with
   the statistics ``<data dir>/library`` already has, else the shipped ones (``build.DEFAULTS_DIR``: fitted on
   expert episodes of 4 policy-train seeds of every task, the statistics a fresh data dir starts with anyway, so no
   training split is generated); each episode is one atomic add, so a rerun adds only what is missing;
3. renames the finished library into ``<data dir>/library`` (replacing the empty one, if any).

So ``<data dir>/library`` is either what it was or the whole default library: an interrupted build (Ctrl-C,
``kill -9``, an error) leaves its progress out of sight, and the next call resumes it. One process builds at a time
(an ``flock`` on ``<data dir>/.default-library.lock``); a second one waits, then finds the library there.

The micro-demos use the episodes where they lie (the library stores the pointer ``episodes/default/library``,
relative to the data dir): keep ``<data dir>/episodes/default`` to replay or export them.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import shutil
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterator

from backend.library.atomic_dir import move_into_place
from backend.library.build import DEFAULTS_DIR, build_library
from backend.library.config import (
    EPISODES_DIR, NORM_STATS_FILE, WORKSPACE_FILE, LibraryConfig, default_data_dir, library_root,
)
from backend.library.generate import MANIFEST, generate, read_manifest
from backend.library.generate_config import GenerateConfig
from backend.library.partitions import LIBRARY

STAGING_DIR = ".default-library.partial"  # a data dir of its own, beside the real library
LOCK_FILE = ".default-library.lock"
DEFAULT_NAME = "default"


class DefaultLibraryError(RuntimeError):
    """The default library could not be built (the message says why and what to do)."""


@dataclass
class DefaultLibraryConfig:
    """Args:
    episodes_per_task: library-partition expert episodes per task family. 8 gives nearest-neighbour replay and the
        Retrieval panel 8 demonstrations of every subtask (2996 micro-demos over the 7 families) for ~3 min of one
        core (README, "The first start").
    tasks: task families (empty: every registered one, ``sim.tasks.list_tasks()``).
    workers: generation processes (1: one core; the start is a one-off and the machine may be busy).
    name: the generated dir, ``<data dir>/episodes/<name>``.
    camera_sizes: camera → (width, height) [px]; None: the simulator's defaults (what the workbench's policies and
        retriever read). Tests shrink them.
    """

    episodes_per_task: int = 8
    tasks: tuple[str, ...] = ()
    workers: int = 1
    name: str = DEFAULT_NAME
    camera_sizes: dict[str, tuple[int, int]] | None = field(default=None)

    def __post_init__(self):
        if self.episodes_per_task < 1:
            raise ValueError(f"episodes_per_task must be >= 1, got {self.episodes_per_task}")
        if self.workers < 1:
            raise ValueError(f"workers must be >= 1, got {self.workers}")
        if not self.name or "/" in self.name or self.name.startswith("."):
            raise ValueError(f"name must be a plain directory name, got {self.name!r}")
        self.tasks = tuple(self.tasks)

    def generate_config(self) -> GenerateConfig:
        """Library-partition episodes only (clean: the library partition never runs noise)."""
        return GenerateConfig(name=self.name, tasks=self.tasks, episodes={LIBRARY: self.episodes_per_task},
                              camera_sizes=self.camera_sizes)


def library_counts(data_dir: str | Path) -> tuple[int, int]:
    """(micro-demos, episodes) committed in ``<data dir>/library``; (0, 0) without opening anything when it has no
    tables yet (so asking creates nothing on disk)."""
    root = library_root(data_dir)
    if not (root / "lance").is_dir():
        return 0, 0
    from backend.library.store import Library

    return Library(LibraryConfig(data_dir=data_dir)).counts()


def needs_default_library(data_dir: str | Path) -> bool:
    """True when ``<data dir>/library`` holds no episode at all (a library with teleoperated episodes but no
    micro-demos is the user's, and is left alone)."""
    return library_counts(data_dir) == (0, 0)


def report(msg: str) -> None:
    """A one-line message on stderr that does not break a running tqdm bar."""
    from tqdm import tqdm

    tqdm.write(f"[default library] {msg}", file=sys.stderr)


def ensure_default_library(data_dir: str | Path | None = None, config: DefaultLibraryConfig | None = None,
                           embedder: Callable | None = None, progress: bool = True,
                           say: Callable[[str], None] = report) -> dict | None:
    """Build the default library if ``<data dir>/library`` holds no episode (module docstring); None otherwise.

    Args:
        embedder: ``demos -> (n, vector_dim)`` vectors (a loaded retriever's ``embed_demos``), written in each add's
            own commit so the Retrieval panel can rank the new items at once; None: no vectors
            (``icivla retriever index`` adds them later).
        progress: show tqdm bars (on stderr) for the generation and the build.
        say: where the one-line messages go.
    Returns {"library", "episodes", "micro_demos", "episodes_dir", "generated" (recorded now, not found),
    "seconds" and "cpu_seconds" {generate, build, total}} when it built.
    Raises DefaultLibraryError (the recording was refused, or made no micro-demo at all), KeyboardInterrupt as is
    (what was recorded and built is kept for the next call)."""
    config = config or DefaultLibraryConfig()
    data_dir = Path(data_dir if data_dir is not None else default_data_dir())
    if not needs_default_library(data_dir):
        return None
    data_dir.mkdir(parents=True, exist_ok=True)
    with _build_lock(data_dir, say):
        if not needs_default_library(data_dir):  # another process built it while this one waited
            say(f"{library_root(data_dir)} was built by another process meanwhile")
            return None
        t0, c0 = time.perf_counter(), _cpu_s()
        episodes, generated = _episodes(data_dir, config, progress, say)
        t1, c1 = time.perf_counter(), _cpu_s()
        summary = _build(data_dir, config, episodes, embedder, progress, say)
        t2, c2 = time.perf_counter(), _cpu_s()
    summary.update(episodes_dir=str(episodes), generated=generated,
                   seconds={"generate": round(t1 - t0, 1), "build": round(t2 - t1, 1), "total": round(t2 - t0, 1)},
                   # what it costs whatever else runs on the machine (this process + its finished workers)
                   cpu_seconds={"generate": round(c1 - c0, 1), "build": round(c2 - c1, 1),
                                "total": round(c2 - c0, 1)})
    say(f"done in {t2 - t0:.0f} s: {summary['episodes']} episodes, {summary['micro_demos']} micro-demos in "
        f"{summary['library']}")
    return summary


def _cpu_s() -> float:
    import resource

    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


@contextlib.contextmanager
def _build_lock(data_dir: Path, say) -> Iterator[None]:
    fd = os.open(data_dir / LOCK_FILE, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            say(f"another process is building the default library in {data_dir}; waiting for it")
            fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # releases the lock (the kernel releases it too if this process dies)


def _episodes(data_dir: Path, config: DefaultLibraryConfig, progress: bool, say) -> tuple[Path, bool]:
    """The generated dir to build from, recording it first if needed. Returns (dir, recorded now)."""
    from tqdm import tqdm

    from backend.library.generate_work import RunLockedError, WorkDir

    out = data_dir / EPISODES_DIR / config.name
    gen = config.generate_config()
    if (out / MANIFEST).is_file():
        have = read_manifest(out)["partitions"].get(LIBRARY, {}).get("counts", {})
        say(f"using the episodes already recorded in {out} ({sum(have.values())} library episodes)")
        return out, False
    tasks = gen.task_list()
    work = WorkDir(out)
    resumed = len(work.finished()) if work.exists() and work.matches(gen.to_dict()) else 0
    say(f"no library in {library_root(data_dir)}: recording {config.episodes_per_task} expert episodes of each of "
        f"{len(tasks)} task families into {out}" + (f" (resuming: {resumed} seeds already recorded)" if resumed
                                                      else "") + "; Ctrl-C stops, the next start resumes")
    bar = tqdm(desc="default library: record", unit="ep", total=0, disable=not progress, file=sys.stderr)

    def on_seed(p: dict) -> None:
        bar.total, bar.n = p["total"], p["done"]
        bar.set_postfix(kept=p["kept"], last=f"{p['task']}:{p['seed']}{'' if p['success'] else ' FAIL'}",
                        refresh=False)
        bar.refresh()

    try:
        manifest = generate(gen, out, workers=config.workers, progress=on_seed)
    except (ValueError, RunLockedError) as e:  # ConfigMismatchError is a ValueError
        raise DefaultLibraryError(f"cannot record the default episodes into {out}: {e}. Remove {work.path} (an "
                                  f"unfinished run of another config) or start with --no-default-library") from e
    finally:
        bar.close()
    short = manifest["partitions"][LIBRARY]["shortfall"]
    if short:
        say(f"warning: the experts fell short for {short} (the library has fewer episodes of those tasks)")
    return out, True


def _build(data_dir: Path, config: DefaultLibraryConfig, episodes: Path, embedder, progress: bool, say) -> dict:
    """Fill the staging library from ``episodes`` and rename it into ``<data dir>/library``."""
    from tqdm import tqdm

    from backend.library.store import Library

    staging = data_dir / STAGING_DIR
    root = library_root(staging)
    root.mkdir(parents=True, exist_ok=True)
    for name in (NORM_STATS_FILE, WORKSPACE_FILE):  # the statistics the micro-demos are cut with
        if not (root / name).is_file():
            own = library_root(data_dir) / name
            tmp = root / f".{name}.tmp"
            shutil.copyfile(own if own.is_file() else DEFAULTS_DIR / name, tmp)
            tmp.replace(root / name)
    lib = Library(LibraryConfig(data_dir=staging))  # recovers whatever a killed build left uncommitted
    have = lib.counts()[1]
    say(f"building the library from {episodes / LIBRARY}" + (f" (resuming: {have} episodes already in)" if have
                                                              else ""))
    lib.set_embedder(embedder)
    bar = tqdm(desc="default library: build", unit="ep", total=0, disable=not progress, file=sys.stderr)

    def on_episode(i: int, n: int) -> None:
        bar.total = n
        bar.update(1)

    try:
        # the pointer is relative to the data dir the library will live in, not to the staging dir
        res = build_library(lib, episodes, progress=on_episode,
                            dataset_path=str(Path(EPISODES_DIR) / config.name / LIBRARY))
    finally:
        bar.close()
    n_demos, n_episodes = lib.counts()
    sizes = lib.compact(keep_versions_s=0)  # nobody else reads the staging library: drop every old version
    del lib
    if not n_demos:
        raise DefaultLibraryError(f"{episodes / LIBRARY} made no micro-demos; nothing to serve")
    move_into_place(root, library_root(data_dir), overwrite=True)  # an empty library there is replaced whole
    shutil.rmtree(staging, ignore_errors=True)
    return {"library": str(library_root(data_dir)), "episodes": n_episodes, "micro_demos": n_demos,
            "episodes_added_now": res["episodes_added"], "tables_bytes": sizes["bytes_after"], "config": {
                "episodes_per_task": config.episodes_per_task, "tasks": list(config.generate_config().task_list()),
                "name": config.name}}


__all__ = ["DEFAULT_NAME", "DefaultLibraryConfig", "DefaultLibraryError", "LOCK_FILE", "STAGING_DIR",
           "ensure_default_library", "library_counts", "needs_default_library", "report"]

"""Atomicity of the library: a writer process SIGKILLed mid-operation leaves the library readable and without a
partial episode (``backend/library/store.py``: commit log + snapshot reads + roll-back on open)."""

from __future__ import annotations

import os
import pickle
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from backend.library import Library, LibraryConfig
from backend.library.commit_log import PAUSE_ENV, PAUSE_FILE_ENV
from library_fixtures import builder, cache_dir, cached_episode, variant

ROOT = Path(__file__).resolve().parents[1]

# The child adds (or relabels / deletes) what the test pickled for it, then prints "done"; in "loop" mode it adds
# copies of the episode forever, printing each committed id.
CHILD = textwrap.dedent("""
    import pickle, sys
    from backend.library import Library, LibraryConfig
    data_dir, job = sys.argv[1], sys.argv[2]
    with open(job, "rb") as f:
        job = pickle.load(f)
    lib = Library(LibraryConfig(data_dir=data_dir, compact_every=0))
    print("ready", flush=True)
    if job["op"] == "add":
        lib.add_episode(job["episode"], job["demos"])
    elif job["op"] == "relabel":
        lib.relabel(job["episode_id"], job["subtasks"])
    elif job["op"] == "delete":
        lib.delete_episode(job["episode_id"])
    elif job["op"] == "loop":
        ep, demos = job["episode"], job["demos"]
        for i in range(10_000):
            eid = f"{job['prefix']}-{i:04d}"
            ep.episode_id = eid
            for d in demos:
                d.episode_id, d.demo_id = eid, f"{eid}/{d.subtask_index}/{d.start}"
            lib.add_episode(ep, demos)
            print("added", eid, flush=True)
    print("done", flush=True)
""")


@pytest.fixture(scope="module")
def episode(pytestconfig, tmp_path_factory):
    ep = cached_episode(cache_dir(pytestconfig, tmp_path_factory), seed=0)
    return variant(ep, "base", frames=60)  # short: the child processes pickle, thumbnail and compress less


@pytest.fixture(scope="module")
def make_demos(episode):
    return lambda ep, stride=10: builder([episode], stride).from_episode(ep)


@pytest.fixture
def library_with_one(tmp_path, episode, make_demos):
    """A library holding one committed episode ("base")."""
    lib = Library(LibraryConfig(data_dir=tmp_path, compact_every=0))
    lib.add_episode(episode, make_demos(episode))
    return lib


def start_child(tmp_path: Path, job: dict, pause_at: str | None = None) -> tuple[subprocess.Popen, Path]:
    job_file = tmp_path / f"job-{time.monotonic_ns()}.pkl"
    with open(job_file, "wb") as f:
        pickle.dump(job, f)
    marker = tmp_path / f"paused-{time.monotonic_ns()}"
    env = dict(os.environ)
    env.pop(PAUSE_ENV, None)
    if pause_at:
        env[PAUSE_ENV], env[PAUSE_FILE_ENV] = pause_at, str(marker)
    proc = subprocess.Popen([sys.executable, "-c", CHILD, str(tmp_path), str(job_file)], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    return proc, marker


def wait_for(path: Path, proc: subprocess.Popen, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while not path.exists():
        if proc.poll() is not None:
            raise AssertionError(f"child exited ({proc.returncode}) before pausing: {proc.stderr.read()[-2000:]}")
        if time.monotonic() > deadline:
            proc.kill()
            raise AssertionError("child never reached its pause point")
        time.sleep(0.02)


def kill(proc: subprocess.Popen) -> None:
    proc.send_signal(signal.SIGKILL)
    proc.wait(10)
    assert proc.returncode == -signal.SIGKILL


def assert_consistent(lib: Library) -> None:
    """Every committed episode has exactly its micro-demos; no micro-demo without its episode."""
    episodes, n_episodes = lib.list_episodes(limit=10_000)
    demos, n_demos = lib.list_demos(limit=100_000)
    assert (n_demos, n_episodes) == lib.counts()
    per_episode = {}
    for d in demos:
        per_episode[d["episode_id"]] = per_episode.get(d["episode_id"], 0) + 1
    assert per_episode == {e["episode_id"]: e["n_demos"] for e in episodes if e["n_demos"]}
    assert sum(e["n_demos"] for e in episodes) == n_demos


@pytest.mark.parametrize("pause_at", ["after_demos", "after_episode"])
def test_add_killed_between_writes_leaves_no_partial_episode(tmp_path, library_with_one, episode, make_demos,
                                                             pause_at):
    new = variant(episode, "teleop-1", source="teleop")
    demos = make_demos(new)
    before = library_with_one.counts()
    proc, marker = start_child(tmp_path, {"op": "add", "episode": new, "demos": demos}, pause_at)
    try:
        wait_for(marker, proc)
        # The writer is inside add (its micro-demos are written, the commit is not): a reader opened now sees the
        # committed library only.
        reader = Library(LibraryConfig(data_dir=tmp_path))
        assert reader.counts() == before
        assert not reader.has_episode("teleop-1")
        assert reader.list_demos(episode_id="teleop-1")[1] == 0
        assert_consistent(reader)
    finally:
        kill(proc)
    assert (tmp_path / "library/frames/teleop-1.npz").exists()  # the killed add had kept its frames

    lib = Library(LibraryConfig(data_dir=tmp_path))  # opening rolls the uncommitted writes back
    assert lib.counts() == before
    assert not lib.has_episode("teleop-1")
    assert_consistent(lib)
    last = lib.history(limit=1)[0]
    assert last["op"] == "recover" and "rolled back" in last["note"]
    assert not (tmp_path / "library/frames/teleop-1.npz").exists()  # garbage-collected
    # the old reader still reads, and the library takes the same episode again, whole
    assert reader.counts() == before
    res = lib.add_episode(new, demos)
    assert res.n_demos == len(demos)
    assert lib.counts() == (before[0] + len(demos), before[1] + 1)
    assert_consistent(lib)
    assert reader.counts() == lib.counts()  # readers follow new commits


def test_relabel_killed_midway_changes_nothing(tmp_path, library_with_one):
    old = library_with_one.get_episode("base")["subtasks"][1]["instruction"]
    proc, marker = start_child(tmp_path, {"op": "relabel", "episode_id": "base",
                                          "subtasks": {1: {"instruction": "grab the cube"}}}, "after_relabel_demos")
    try:
        wait_for(marker, proc)
    finally:
        kill(proc)
    lib = Library(LibraryConfig(data_dir=tmp_path))
    assert lib.get_episode("base")["subtasks"][1]["instruction"] == old
    labels = {d["subtask_instruction"] for d in lib.list_demos(episode_id="base", limit=1000)[0]
              if d["subtask_index"] == 1}
    assert labels == {old}
    lib.relabel("base", {1: {"instruction": "grab the cube"}})
    labels = {d["subtask_instruction"] for d in lib.list_demos(episode_id="base", limit=1000)[0]
              if d["subtask_index"] == 1}
    assert labels == {"grab the cube"}


def test_delete_killed_midway_keeps_the_whole_episode(tmp_path, library_with_one):
    before = library_with_one.counts()
    proc, marker = start_child(tmp_path, {"op": "delete", "episode_id": "base"}, "after_delete_demos")
    try:
        wait_for(marker, proc)
        assert Library(LibraryConfig(data_dir=tmp_path)).counts() == before
    finally:
        kill(proc)
    lib = Library(LibraryConfig(data_dir=tmp_path))
    assert lib.counts() == before and lib.has_episode("base")
    assert_consistent(lib)
    lib.load_episode("base")  # its frames were not collected
    assert lib.delete_episode("base") == before[0]
    assert lib.counts() == (0, 0)


def test_sigkill_at_random_points_of_repeated_adds(tmp_path, episode, make_demos):
    """A child adds big episodes (one micro-demo per frame) in a loop; kill it at arbitrary moments, twice."""
    demos = make_demos(episode, stride=1)
    assert len(demos) == episode.length
    committed = 0
    for round_, delay in enumerate((0.05, 0.21)):
        proc, _ = start_child(tmp_path, {"op": "loop", "prefix": f"loop{round_}", "episode": episode,
                                         "demos": demos})
        try:
            assert proc.stdout.readline().strip() == "ready"
            assert proc.stdout.readline().startswith("added")  # one whole add, then kill during a later one
            time.sleep(delay)
        finally:
            kill(proc)
        lib = Library(LibraryConfig(data_dir=tmp_path))
        assert_consistent(lib)
        n_demos, n_episodes = lib.counts()
        assert n_episodes > committed and n_demos == n_episodes * len(demos)
        committed = n_episodes
        for e in lib.list_episodes(limit=10_000)[0]:
            assert lib.list_demos(episode_id=e["episode_id"], limit=1)[1] == len(demos)
    assert lib.stats()["frames_bytes"] > 0
    kept = sorted(p.name for p in (tmp_path / "library/frames").iterdir())
    assert kept == sorted(f"{e['episode_id']}.npz" for e in lib.list_episodes(limit=10_000)[0])

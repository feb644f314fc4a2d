"""Recording episodes to .rrd: entities and step counts read back with rerun.chunk.RrdReader, atomic writes, the API."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import rerun as rr
from fastapi.testclient import TestClient
from rerun.chunk import RrdReader

from backend.api import create_app
from backend.runtime import ExpertSession
from backend.runtime.recording import (
    ReplayViewer, RunRecorder, find_recording, list_recordings, read_summary, read_texts, recordings_dir,
)
from backend.runtime.recording.rrd_writer import camera_entity, gripper_entity, joint_entity
from sim.constants import ARMS

CAMERAS = {"overhead": (96, 128), "wrist_left": (72, 96), "wrist_right": (72, 96)}
PER_STEP = (
    [camera_entity(k) for k in CAMERAS]
    + [joint_entity(a, w) for a in ARMS for w in ("position", "target")]
    + [gripper_entity(a, "position") for a in ARMS]
    + ["subtask/index"]
)
REPO = Path(__file__).resolve().parents[1]


def fake_step(t: int, rng: np.random.Generator):
    images = {k: rng.integers(0, 255, (h, w, 3), dtype=np.uint8) for k, (h, w) in CAMERAS.items()}
    obs = SimpleNamespace(images=images, proprio=rng.normal(size=14).astype(np.float32),
                          gripper_pos=np.array([[-0.2, 0.1, 0.2 + 0.01 * t], [0.2, 0.1, 0.2]], np.float32))
    sub = min(t // 4, 2)
    info = {"step": t, "subtask_index": sub, "subtask_instruction": None if sub == 2 else f"do part {sub + 1}"}
    return obs, info, rng.normal(size=14)


def record_fake(directory: Path, n_steps: int, outcome: str | None = "success") -> Path:
    rng = np.random.default_rng(0)
    rec = RunRecorder.create(directory, "test", "FakeTask", 3)
    rec.log_episode("do the fake task", ["do part 1", "do part 2"], task="FakeTask", seed=3)
    for t in range(n_steps):
        rec.log_env_step(*fake_step(t, rng))
    rec.log("retrieval/confidence", rr.Scalars(0.5))  # the door for later entities
    return rec.close(outcome)


def test_recording_reads_back_with_entities_and_steps(tmp_path):
    path = record_fake(tmp_path, 10)
    assert path.name.endswith("_test_FakeTask_seed3.rrd")
    reader = RrdReader(path)
    assert [r.application_id for r in reader.recordings()] == ["icivla"]
    assert len(reader.store()) > 0  # the footer (manifest) was written
    s = read_summary(path)
    for entity in PER_STEP:
        assert s.entities.get(entity) == 10, entity
    for arm in ARMS:
        assert s.entities[gripper_entity(arm, "path")] == 9  # one segment between consecutive steps
    assert s.entities["retrieval/confidence"] == 1
    assert {"step", "time"} <= s.timelines
    assert s.steps == list(range(10))
    assert read_texts(path, "subtask/log") == ["subtask 1: do part 1", "subtask 2: do part 2", "all subtasks done (2)"]
    assert read_texts(path, "episode/outcome") == ["success"]
    assert "do the fake task" in read_texts(path, "episode")[0]


def test_write_is_atomic(tmp_path):
    rng = np.random.default_rng(1)
    rec = RunRecorder.create(tmp_path, "test", "FakeTask", 0)
    for t in range(3):
        rec.log_env_step(*fake_step(t, rng))
    rec._rec.flush()
    assert [p.name for p in tmp_path.iterdir()] == [rec.tmp_path.name]
    assert rec.tmp_path.stat().st_size > 0 and list_recordings(tmp_path) == []
    path = rec.close("stopped")
    assert [p.name for p in tmp_path.iterdir()] == [path.name]
    assert [r.name for r in list_recordings(tmp_path)] == [path.name]
    aborted = RunRecorder.create(tmp_path, "test", "Aborted", 0)
    aborted.log_env_step(*fake_step(0, rng))
    aborted.abort()
    assert [p.name for p in tmp_path.iterdir()] == [path.name]


def test_a_crashed_writer_leaves_only_a_tmp_file(tmp_path):
    code = textwrap.dedent(f"""
        import os, sys
        import numpy as np
        sys.path.insert(0, {str(REPO)!r})
        from backend.runtime.recording import RunRecorder
        rec = RunRecorder.create({str(tmp_path)!r}, "test", "Crash", 0)
        rec.log_step(0, images={{"overhead": np.zeros((8, 8, 3), np.uint8)}}, proprio=np.zeros(14))
        os._exit(3)
    """)
    assert subprocess.run([sys.executable, "-c", code], timeout=60).returncode == 3
    names = [p.name for p in tmp_path.iterdir()]
    assert len(names) == 1 and names[0].endswith(".rrd.tmp")
    assert list_recordings(tmp_path) == []


def test_listing_is_newest_first_and_names_are_checked(tmp_path):
    for i, name in enumerate(["b.rrd", "a.rrd", "c.rrd"]):
        (tmp_path / name).write_bytes(b"x" * (i + 1))
        os.utime(tmp_path / name, (1000 + i, 1000 + i))
    (tmp_path / "d.rrd.tmp").write_bytes(b"partial")
    assert [r.name for r in list_recordings(tmp_path)] == ["c.rrd", "a.rrd", "b.rrd"]
    assert find_recording(tmp_path, "a.rrd") == tmp_path / "a.rrd"
    for bad in ("../a.rrd", "d.rrd.tmp", "missing.rrd", str(tmp_path / "a.rrd")):
        with pytest.raises(FileNotFoundError):
            find_recording(tmp_path, bad)


def test_recordings_dir_follows_the_data_dir(monkeypatch, tmp_path):
    monkeypatch.setenv("ICIVLA_DATA_DIR", str(tmp_path))
    assert recordings_dir() == tmp_path / "recordings"
    monkeypatch.delenv("ICIVLA_DATA_DIR")
    assert recordings_dir() == Path("data") / "recordings"


def test_every_expert_run_is_recorded(tmp_path):
    from sim import list_tasks

    task = list_tasks()[0]
    session = ExpertSession(speed=None, recordings_dir=tmp_path).start()
    try:
        session.load(task, seed=0).result(timeout=120)
        assert list_recordings(tmp_path) == []  # a reset alone records nothing
        done = session.run(task, seed=0).result(timeout=120)
    finally:
        session.stop()
    assert done.status == "done"
    (info,) = list_recordings(tmp_path)
    assert info.name.endswith(f"_expert_{task}_seed0.rrd")
    assert [p.name for p in tmp_path.iterdir()] == [info.name]
    s = read_summary(info.path)
    for entity in PER_STEP + [gripper_entity(a, "path") for a in ARMS]:
        assert entity in s.entities, entity
    assert s.steps == list(range(done.step + 1))  # step 0 (after reset) .. the last control step
    assert s.entities[camera_entity("overhead")] == done.step + 1
    assert read_texts(info.path, "episode/outcome") == ["success" if done.success else f"failed: {done.failure}"]
    assert len(read_texts(info.path, "subtask/log")) == done.subtask_index + 1
    print(f"\n{task}: {done.step} steps, {info.size_bytes / 1e3:.0f} kB")


def test_api_lists_recordings(tmp_path):
    first = record_fake(tmp_path, 2)
    os.utime(first, (1000, 1000))
    second = record_fake(tmp_path, 3)
    with ReplayViewer() as replay, TestClient(create_app(recordings_dir=tmp_path, replay=replay),
                                               base_url="http://127.0.0.1") as client:
        r = client.get("/api/recordings")
        assert r.status_code == 200
        body = r.json()
        assert body["directory"] == str(tmp_path)
        assert [x["name"] for x in body["recordings"]] == [second.name, first.name]
        assert body["recordings"][0]["size_bytes"] == second.stat().st_size
        assert client.get("/api/recordings/replay").json() == {"running": False, "name": None, "url": None}
        assert client.post("/api/recordings/nope.rrd/replay").status_code == 404
        assert client.post("/api/recordings/..%2Fx.rrd/replay").status_code == 404

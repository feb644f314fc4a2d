"""ExpertSession: the background expert runtime the UI reads from (real env, real expert)."""

from __future__ import annotations

import time

import numpy as np
import pytest

from backend.runtime import ExpertSession
from sim import UnknownTaskError, list_tasks


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    s = ExpertSession(speed=None, recordings_dir=tmp_path_factory.mktemp("recordings")).start()
    yield s
    s.stop()
    assert not s.running


def test_load_publishes_initial_state(session):
    task = list_tasks()[0]
    snap = session.load(task, seed=3).result(timeout=120)
    assert snap.status == "ready" and snap.task == task and snap.seed == 3
    assert snap.step == 0 and snap.subtask_index == 0 and snap.subtasks
    assert snap.subtask_instruction == snap.subtasks[0]
    assert snap.instruction
    assert {"overhead", "wrist_left", "wrist_right"} <= set(snap.images)
    nbody = snap.model.nbody
    assert snap.body_pos.shape == (nbody, 3) and snap.body_quat.shape == (nbody, 4)
    assert np.allclose(np.linalg.norm(snap.body_quat, axis=1), 1.0, atol=1e-6)


def test_run_expert_advances_subtasks(session):
    task = list_tasks()[0]
    first = session.load(task, seed=0).result(timeout=120)
    done = session.run(task, seed=0).result(timeout=120)
    assert done.status == "done"
    assert done.step > 0 and done.subtask_index > 0
    assert done.frame > first.frame and done.episode_id > first.episode_id
    assert done.model_id == first.model_id  # same task: the env is reused
    assert not np.array_equal(done.images["overhead"], first.images["overhead"])


def test_stop_run_halts_a_run(session):
    task = list_tasks()[0]
    session.load(task, seed=1).result(timeout=120)
    session.speed = 0.25
    try:
        fut = session.run(task, seed=1)
        deadline = time.monotonic() + 30
        while session.snapshot().step < 3 and time.monotonic() < deadline:
            time.sleep(0.02)
        session.stop_run()
        snap = fut.result(timeout=30)
    finally:
        session.speed = None
    assert snap.status == "stopped"
    assert 0 < snap.step < snap.max_steps


def test_unknown_task_reports_an_error(session):
    fut = session.load("NoSuchTask", seed=0)
    with pytest.raises(UnknownTaskError, match="NoSuchTask"):
        fut.result(timeout=30)
    snap = session.snapshot()
    assert snap.status == "error" and "NoSuchTask" in snap.error

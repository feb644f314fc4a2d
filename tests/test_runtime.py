"""The runtime's shared worker and owner: a third session type is a small ``EpisodeSession`` subclass that runs,
records and stops like the expert; the owner keeps one session driving the robot and says which one is live; the
worker skips cancelled commands and chains a command's Future to the run it starts."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from backend.runtime import EpisodeSession, ExpertSession, SessionOwner, TeleopSession
from backend.runtime.recording import list_recordings, read_texts
from sim import EnvConfig

TASK = "SingleArmGrasp"
NO_RENDER = EnvConfig(render=False)


class HoldSession(EpisodeSession):
    """A third session type, as a policy rollout would be: its actor holds the arms at the reset pose."""

    name = kind = "hold"
    source = "hold the reset pose"

    def begin(self, env):
        self.action = env.last_action.copy()  # the neutral pose the reset commanded

    def act(self, obs):
        return self.action


def wait_for(pred, timeout: float = 60.0, what: str = "condition") -> None:
    deadline = time.monotonic() + timeout
    while not pred():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.01)


def test_a_new_session_type_runs_records_and_stops(tmp_path):
    s = HoldSession(EnvConfig(render=False, max_steps=30), speed=None, recordings_dir=tmp_path).start()
    try:
        first = s.load(TASK, seed=2).result(timeout=120)
        assert first.session == "hold" and first.status == "ready" and first.max_steps == 30
        done = s.run(TASK, seed=2).result(timeout=120)
        assert done.status == "done" and done.step == 30 and not done.success
        assert done.episode_id > first.episode_id and done.model_id == first.model_id
        [rec] = list_recordings(tmp_path)
        assert "_hold_SingleArmGrasp_seed2" in rec.name
        assert any("time limit" in t for t in read_texts(rec.path, "episode/outcome"))
        s.speed = 0.5  # 25 steps/s: slow enough to stop mid-run
        run = s.run(TASK, seed=3)
        wait_for(lambda: s.snapshot().status == "running" and s.snapshot().step > 2, what="the run to start")
        s.stop_run()
        stopped = run.result(timeout=30)
        assert stopped.status == "stopped" and 0 < stopped.step < 30
    finally:
        s.stop()
    assert not s.running


def test_worker_skips_cancelled_commands_and_the_latest_command_wins():
    s = HoldSession(NO_RENDER, speed=None, record=False).start()
    try:
        gate = threading.Event()
        busy = s.submit(gate.wait, 30)  # occupies the worker thread
        load = s.load(TASK, seed=0)
        s.stop_run()  # queued after the load: the load never starts
        gate.set()
        assert busy.result(timeout=30) is True
        assert load.cancelled()
        assert s.load(TASK, seed=1).result(timeout=120).seed == 1
    finally:
        s.stop()


@pytest.fixture
def owner(tmp_path):
    expert = ExpertSession(NO_RENDER, speed=0.5, record=False)  # slow: a run lasts long enough to be interrupted
    teleop = TeleopSession(NO_RENDER, speed=None, record_rrd=False, data_dir=tmp_path)
    o = SessionOwner(expert=expert, teleop=teleop).start()
    yield o
    o.stop()


def test_owner_keeps_one_session_driving_and_names_the_live_one(owner):
    expert, teleop = owner.sessions["expert"], owner.sessions["teleop"]
    assert owner.live is expert and owner.default is expert
    run = expert.run(TASK, seed=0)
    wait_for(lambda: expert.snapshot().status == "running", what="the expert run")
    assert owner.live is expert

    snap = teleop.engage(TASK, seed=0).result(timeout=120)  # claims the sim: the expert's run ends
    assert snap.engaged and owner.live is teleop
    assert run.result(timeout=30).status == "stopped"
    assert not expert.ticking

    again = expert.run(TASK, seed=1)  # claims it back: teleop disengages
    assert owner.live is expert
    wait_for(lambda: not teleop.snapshot().engaged, what="teleop to disengage")
    assert not teleop.ticking
    expert.stop_run()
    assert again.result(timeout=30).status == "stopped"

    teleop.engage(TASK, seed=0).result(timeout=120)
    assert owner.live is teleop
    teleop.disengage().result(timeout=30)  # releasing shows the default session again
    assert owner.live is expert
    assert np.all(np.isfinite(expert.snapshot().body_pos))


def test_a_failed_engage_gives_the_sim_back(owner):
    from sim import UnknownTaskError

    teleop = owner.sessions["teleop"]
    with pytest.raises(UnknownTaskError):
        teleop.engage("NoSuchTask").result(timeout=30)
    assert owner.live is owner.default and "NoSuchTask" in teleop.snapshot().message


def test_a_session_belongs_to_one_owner():
    s = HoldSession(NO_RENDER)
    SessionOwner(hold=s)
    with pytest.raises(ValueError, match="another owner"):
        SessionOwner(again=s)
    with pytest.raises(ValueError, match="at least one"):
        SessionOwner()

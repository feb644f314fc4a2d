"""EpisodeSession: reset a task to a seed, then act at every tick until the episode ends — the shape of an expert
run and of a policy rollout — recording each run to a rerun ``.rrd``.

    session = ExpertSession(recordings_dir="data/recordings").start()    # an EpisodeSession
    session.load("SingleArmGrasp", seed=0).result(timeout=60)             # reset only
    done = session.run("SingleArmGrasp", seed=0)                          # reset + act until the end (a Future)
    session.snapshot()                                                    # latest images, subtask, poses
    session.stop_run(); done.result().status == "stopped"; session.stop()

A subclass gives the actor: ``begin(env)`` once per run after the reset, ``act(obs)`` → a (14,) action every tick.
The run's Future gives the last ``Snapshot`` (status "done", or "stopped" when ``stop_run``, another command or
another session's claim ended it) or the exception that ended it. Every run is recorded to
``<recordings_dir>/<time>_<kind>_<task>_seed<seed>.rrd`` (``backend.runtime.recording``); a recording problem is
logged and never stops the run. The latest command wins: a ``load``/``run``/``stop_run`` cancels this session's
commands that have not started yet.
"""

from __future__ import annotations

import logging
import threading
from concurrent.futures import Future
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from backend.runtime.recording import RunRecorder
from backend.runtime.recording import recordings_dir as default_recordings_dir
from backend.runtime.snapshot import Snapshot
from backend.runtime.worker import SessionWorker

log = logging.getLogger(__name__)


@dataclass
class _Run:
    done: Future
    recorder: RunRecorder | None


class EpisodeSession(SessionWorker):
    """Args:
    env_config: a ``sim.EnvConfig`` (None: the default).
    speed: control steps run at ``speed`` × real time at most (None: as fast as the machine allows).
    recordings_dir: where each run's ``.rrd`` goes (None: ``$ICIVLA_DATA_DIR/recordings`` or ``./data/recordings``).
    record: write a recording of every run.
    """

    name = "episode"
    kind = "episode"  # names the recordings: <time>_<kind>_<task>_seed<seed>.rrd
    source = "episode"  # the recording's "source" line

    def __init__(self, env_config=None, speed: float | None = 1.0, recordings_dir: str | Path | None = None,
                 record: bool = True):
        super().__init__(env_config, speed)
        self.recordings_dir = Path(recordings_dir) if recordings_dir else default_recordings_dir()
        self.record = record
        self._queued: list[Future] = []  # this session's commands not started yet (the latest command wins)
        self._queued_lock = threading.Lock()
        self._run: _Run | None = None  # worker thread

    # --- the actor (subclasses) --------------------------------------------------------------------------------
    def begin(self, env) -> None:
        """A run starts on ``env``, just reset (e.g. build the expert, reset the policy)."""

    def act(self, obs) -> np.ndarray:
        """The (14,) action for this tick, from ``obs`` (the observation after the last step)."""
        raise NotImplementedError

    def step_limit(self, env) -> int:
        """Control steps after which a run ends (a time limit): the task's own by default."""
        return env.max_steps

    # --- commands (any thread) ---------------------------------------------------------------------------------
    def load(self, task: str, seed: int = 0) -> Future:
        """Build the task's env if needed and reset it to ``seed`` (ends a run in progress). Future → Snapshot."""
        return self._command(self._do_load, task, int(seed))

    def run(self, task: str, seed: int = 0) -> Future:
        """Claim the sim, reset ``task`` to ``seed`` and act until success, failure or the step limit.
        Future → the last Snapshot."""
        self.claim()
        return self._command(self._do_run, task, int(seed))

    def stop_run(self) -> None:
        """Stop the run in progress and drop commands not yet started (nothing when not started)."""
        if self.running:
            self._command(self._do_stop)

    def yield_sim(self) -> None:
        self.stop_run()

    def _command(self, fn, *args) -> Future:
        with self._queued_lock:
            fut = self.submit(fn, *args)
            stale, self._queued = self._queued, [fut]
        for f in stale:
            f.cancel()  # a no-op for a command already running or done
        return fut

    # --- worker thread -----------------------------------------------------------------------------------------
    def _reset(self, task: str, seed: int) -> Snapshot:
        self._end_run("stopped")
        self.publish(status="loading", task=task, seed=seed, error=None)
        env = self.build_env(task)
        return self.reset_env(seed, status="ready", max_steps=self.step_limit(env))

    def _do_load(self, task: str, seed: int) -> Snapshot:
        return self._reset(task, seed)

    def _do_run(self, task: str, seed: int) -> Future:
        self._reset(task, seed)
        env = self.env
        self.begin(env)
        self._run = _Run(Future(), self._open_recorder(env))
        self.publish(status="running")
        self.start_ticking()
        return self._run.done

    def _do_stop(self) -> None:
        self._end_run("stopped")

    def tick(self) -> None:
        env = self.env
        self.obs, info = env.step(self.act(self.obs))
        rec = self._run.recorder
        if rec is not None:
            rec.log_env_step(self.obs, info, env.last_action)
        self.publish(ticks_per_s=self.tick_rate, **self.scene_state(info))
        if info["terminated"] or env.step_count >= self.step_limit(env):
            self._end_run("done", "success" if info["success"] else f"failed: {info['failure'] or 'time limit'}")

    def tick_failed(self, e: Exception) -> None:
        log.exception("%s session: the run failed", self.name)
        self._end_run("error", f"error: {type(e).__name__}: {e}", error=e)

    def on_exit(self) -> None:
        self._end_run("stopped")

    def _end_run(self, status: str, outcome: str | None = None, error: Exception | None = None) -> None:
        """Stop ticking, close the recording with ``outcome`` (default: ``status``), publish ``status`` and resolve
        the run's Future (nothing when no run is in progress)."""
        run, self._run = self._run, None
        self.stop_ticking()
        if run is None:
            return
        self._close_recorder(run.recorder, outcome or status)
        if error is not None:
            self.publish(status="error", error=f"{type(error).__name__}: {error}")
            run.done.set_exception(error)
        else:
            run.done.set_result(self.publish(status=status))

    def _open_recorder(self, env) -> RunRecorder | None:
        """A recorder for this run with step 0 (the state after reset) logged; None when off or on failure."""
        if not self.record:
            return None
        seed = self.snapshot().seed
        try:
            rec = RunRecorder.create(self.recordings_dir, self.kind, env.task.name, seed)
            rec.log_episode(env.instruction, [s.instruction for s in env.episode.subtasks], task=env.task.name,
                            seed=seed, source=self.source)
            rec.log_env_step(self.obs, env.info(), env.last_action)
            return rec
        except Exception:  # a recording problem must not stop the run
            log.exception("%s session: could not start a recording in %s", self.name, self.recordings_dir)
            return None

    def _close_recorder(self, rec: RunRecorder | None, outcome: str) -> None:
        if rec is not None and not rec.closed:
            try:
                rec.close(outcome)
            except Exception:
                log.exception("%s session: could not finish the recording %s", self.name, rec.path)


__all__ = ["EpisodeSession"]

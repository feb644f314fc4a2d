"""ExpertSession: one env, driven by the scripted expert on a background thread, at up to real time.

    session = ExpertSession().start()
    session.load("SingleArmGrasp", seed=0).result(timeout=60)   # reset only
    session.run_expert("SingleArmGrasp", seed=0)                 # reset + run the expert (returns a Future)
    snap = session.snapshot()                                     # latest images, subtask, poses (thread-safe)
    session.stop_expert(); session.stop()

All MuJoCo and rendering work happens on the one worker thread (an EGL context is bound to the thread using it).
Every expert run is recorded to ``<recordings_dir>/<time>_expert_<task>_seed<seed>.rrd`` (``backend.recording``).
"""

from __future__ import annotations

import dataclasses
import logging
import queue
import threading
import time
from concurrent.futures import Future
from pathlib import Path

from backend.recording import RunRecorder
from backend.recording import recordings_dir as default_recordings_dir
from backend.snapshot import Snapshot

log = logging.getLogger(__name__)
CONTROL_HZ = 50


class ExpertSession:
    """Args:
    env_config: a ``sim.EnvConfig`` (None: the default).
    speed: control steps run at ``speed`` × real time at most (None: as fast as the machine allows).
    recordings_dir: where each run's ``.rrd`` goes (None: ``$ICIVLA_DATA_DIR/recordings`` or ``./data/recordings``).
    record: write a recording of every expert run.
    """

    def __init__(self, env_config=None, speed: float | None = 1.0, recordings_dir: str | Path | None = None,
                 record: bool = True):
        self.env_config = env_config
        self.speed = speed
        self.recordings_dir = Path(recordings_dir) if recordings_dir else default_recordings_dir()
        self.record = record
        self._obs = None  # the observation after the last reset (step 0 of a recording)
        self._cmds: queue.Queue = queue.Queue()
        self._lock = threading.Lock()
        self._snap = Snapshot()
        self._epoch = 0  # bumped by every command and by stop_expert(); a run stops when it changes
        self._thread: threading.Thread | None = None
        self._env = None
        self._model_id = 0
        self._episode_id = 0

    # --- lifecycle ---------------------------------------------------------------------------------------------
    def start(self) -> "ExpertSession":
        if self._thread is None:
            self._thread = threading.Thread(target=self._worker, name="expert-session", daemon=True)
            self._thread.start()
        return self

    def stop(self, timeout: float = 10.0) -> None:
        """Stop any run, close the env and end the worker thread."""
        if self._thread is None:
            return
        with self._lock:
            self._epoch += 1
        self._cmds.put(None)
        self._thread.join(timeout)
        if self._thread.is_alive():
            log.warning("expert session thread did not stop within %.1f s", timeout)
        self._thread = None

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    # --- commands (any thread) ---------------------------------------------------------------------------------
    def load(self, task: str, seed: int = 0) -> Future:
        """Build the task's env if needed and reset it (stops a run in progress)."""
        return self._submit("load", task, seed)

    def run_expert(self, task: str, seed: int = 0) -> Future:
        """Reset ``task`` to ``seed`` and run its expert until success, failure or the step limit."""
        return self._submit("run", task, seed)

    def stop_expert(self) -> None:
        """Stop the run in progress (and drop commands not yet started)."""
        with self._lock:
            self._epoch += 1

    def snapshot(self) -> Snapshot:
        with self._lock:
            return self._snap

    def _submit(self, kind: str, task: str, seed: int) -> Future:
        if not self.running:
            raise RuntimeError("ExpertSession is not started")
        fut: Future = Future()
        with self._lock:
            self._epoch += 1
            epoch = self._epoch
        self._cmds.put((kind, task, int(seed), epoch, fut))
        return fut

    def _current(self, epoch: int) -> bool:
        with self._lock:
            return self._epoch == epoch

    def _publish(self, **changes) -> Snapshot:
        with self._lock:
            self._snap = dataclasses.replace(self._snap, frame=self._snap.frame + 1, **changes)
            return self._snap

    # --- worker thread -----------------------------------------------------------------------------------------
    def _worker(self) -> None:
        try:
            while True:
                cmd = self._cmds.get()
                if cmd is None:
                    break
                kind, task, seed, epoch, fut = cmd
                if not self._current(epoch):
                    fut.cancel()
                    continue
                try:
                    self._reset(task, seed)
                    if kind == "run":
                        self._run(epoch)
                    fut.set_result(self.snapshot())
                except Exception as e:  # report to the UI and the caller, keep serving
                    log.exception("expert session: %s %s failed", kind, task)
                    self._publish(status="error", error=f"{type(e).__name__}: {e}")
                    fut.set_exception(e)
        finally:
            if self._env is not None:
                self._env.close()
                self._env = None

    def _reset(self, task: str, seed: int) -> None:
        from sim import make_env

        self._publish(status="loading", task=task, seed=seed, error=None)
        if self._env is None or self._env.task.name != task:
            if self._env is not None:
                self._env.close()
                self._env = None
            self._env = make_env(task, self.env_config)
            self._model_id += 1
        obs = self._obs = self._env.reset(seed=seed)
        self._episode_id += 1
        env = self._env
        self._publish(
            status="ready", model_id=self._model_id, model=env.model, episode_id=self._episode_id,
            max_steps=env.max_steps, instruction=env.instruction,
            subtasks=tuple(s.instruction for s in env.episode.subtasks),
            geom_rgba=env.model.geom_rgba.copy(), steps_per_s=0.0, **self._state(obs, env.info()),
        )

    def _run(self, epoch: int) -> None:
        from sim.experts import make_expert

        env = self._env
        expert = make_expert(env)
        self._publish(status="running")
        period = None if not self.speed else 1.0 / (CONTROL_HZ * self.speed)
        t0 = time.perf_counter()
        info = env.info()
        rec = self._open_recorder(env, info)
        try:
            for _ in range(env.max_steps - env.step_count):
                if not self._current(epoch):
                    self._close_recorder(rec, "stopped")
                    self._publish(status="stopped")
                    return
                obs, info = env.step(expert.act())
                if rec is not None:
                    rec.log_env_step(obs, info, env.last_action)
                elapsed = time.perf_counter() - t0
                self._publish(steps_per_s=env.step_count / max(elapsed, 1e-6), **self._state(obs, info))
                if info["terminated"]:
                    break
                if period is not None:
                    lag = env.step_count * period - (time.perf_counter() - t0)
                    if lag > 0:
                        time.sleep(lag)
        except Exception as e:
            self._close_recorder(rec, f"error: {type(e).__name__}: {e}")
            raise
        self._close_recorder(rec, "success" if info["success"] else f"failed: {info['failure'] or 'time limit'}")
        self._publish(status="done")

    def _open_recorder(self, env, info: dict) -> RunRecorder | None:
        """A recorder for this run with step 0 (the state after reset) logged; None when off or on failure."""
        if not self.record:
            return None
        try:
            rec = RunRecorder.create(self.recordings_dir, "expert", env.task.name, self._snap.seed)
            rec.log_episode(env.instruction, [s.instruction for s in env.episode.subtasks], task=env.task.name,
                            seed=self._snap.seed, source="scripted expert")
            rec.log_env_step(self._obs, info, env.last_action)
            return rec
        except Exception:  # a recording problem must not stop the run
            log.exception("expert session: could not start a recording in %s", self.recordings_dir)
            return None

    def _close_recorder(self, rec: RunRecorder | None, outcome: str) -> None:
        if rec is not None and not rec.closed:
            try:
                rec.close(outcome)
            except Exception:
                log.exception("expert session: could not finish the recording %s", rec.path)

    def _state(self, obs, info: dict) -> dict:
        d = self._env.data
        return {
            "step": info["step"], "subtask_index": info["subtask_index"], "success": bool(info["success"]),
            "failure": info["failure"], "images": dict(obs.images),
            "body_pos": d.xpos.copy(), "body_quat": d.xquat.copy(),
        }

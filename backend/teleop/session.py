"""TeleopSession: one env driven by an operator's gripper targets (``sim.teleop``) on its own worker thread.

Like ``ExpertSession`` (whose API this leaves alone), one worker thread owns the env, the IK controller and the
renderer (EGL contexts are bound to the thread using them); other threads send it commands (each answered by a
``Future``) and read the latest immutable ``TeleopSnapshot``. Between commands the worker ticks at ``CONTROL_HZ``
× ``speed`` while engaged. The frames of a recording go to a ``RecordingBuffer`` (``backend.teleop.buffer``); Save
runs ``backend.teleop.save`` on a separate library thread, so the sim keeps ticking.
"""

from __future__ import annotations

import dataclasses
import logging
import queue
import threading
import time
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Callable

from backend.library.schema import SubtaskSpan
from backend.recording import recordings_dir as default_recordings_dir
from backend.teleop.buffer import RecordingBuffer, open_recorder
from backend.teleop.exceptions import TeleopError
from backend.teleop.inputs import OperatorInputs
from backend.teleop.save import open_library, save_recording
from backend.teleop.snapshot import SaveResult, TeleopSnapshot, scene_state

log = logging.getLogger(__name__)
CONTROL_HZ = 50
_TICK = object()


class TeleopSession:
    """Args:
    env_config: a ``sim.EnvConfig`` (None: the default, three cameras rendered every tick).
    speed: ticks run at ``speed`` × real time at most (None: as fast as the machine allows).
    recordings_dir: where each recording's ``.rrd`` goes (None: ``$ICIVLA_DATA_DIR/recordings`` or ./data/...).
    record_rrd: write the ``.rrd`` files.
    library: a ``backend.library.store.Library``, a callable returning one (opened on first use), or None: a
        ``Library`` in ``data_dir``.
    data_dir: the library's data dir when ``library`` is None (None: ``$ICIVLA_DATA_DIR`` or ./data).
    to_microdemos: episode → micro-demos (None: the library's default builder, from the training split's
        statistics in the data dir).
    max_frames: a recording stops by itself after this many ticks (memory: ~80 kB a tick at the default sizes).
    min_frames: a shorter recording is refused at Stop (too short to segment).
    controller_config: a ``sim.teleop.TeleopConfig``.
    """

    def __init__(self, env_config=None, speed: float | None = 1.0, recordings_dir: str | Path | None = None,
                 record_rrd: bool = True, library=None, data_dir: str | Path | None = None,
                 to_microdemos: Callable | None = None, max_frames: int = 3000, min_frames: int = 10,
                 controller_config=None):
        if max_frames < min_frames or min_frames < 1:
            raise ValueError(f"need 1 <= min_frames <= max_frames, got {min_frames}, {max_frames}")
        self.env_config = env_config
        self.speed = speed
        self.recordings_dir = Path(recordings_dir) if recordings_dir else default_recordings_dir()
        self.record_rrd = record_rrd
        self.data_dir = data_dir
        self.to_microdemos = to_microdemos
        self.max_frames, self.min_frames = int(max_frames), int(min_frames)
        self.controller_config = controller_config
        self._library_src = library
        self._library = None
        self._library_lock = threading.Lock()
        self._cmds: queue.Queue = queue.Queue()
        self._lock = threading.Lock()
        self._snap = TeleopSnapshot(max_frames=self.max_frames)
        self._thread: threading.Thread | None = None
        self._io = ThreadPoolExecutor(max_workers=1, thread_name_prefix="teleop-library")
        self._inputs = OperatorInputs()  # applied each tick
        # Worker-thread state.
        self._env = None
        self._ctl = None
        self._obs = None
        self._engaged = False
        self._rec: RecordingBuffer | None = None
        self._model_id = 0
        self._episode_id = 0
        self._tick_times: list[float] = []
        # Pending (stopped, unsaved) recording; guarded by _lock.
        self._pending: tuple[RecordingBuffer, list[SubtaskSpan], Path | None] | None = None
        self._saving = False

    # --- lifecycle ---------------------------------------------------------------------------------------------
    def start(self) -> "TeleopSession":
        if self._thread is None:
            self._thread = threading.Thread(target=self._worker, name="teleop-session", daemon=True)
            self._thread.start()
        return self

    def stop(self, timeout: float = 10.0) -> None:
        """End the worker thread (a recording in progress is aborted) and close the env."""
        if self._thread is None:
            return
        self._cmds.put(None)
        self._thread.join(timeout)
        if self._thread.is_alive():
            log.warning("teleop session thread did not stop within %.1f s", timeout)
        self._thread = None
        self._io.shutdown(wait=True)

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def snapshot(self) -> TeleopSnapshot:
        with self._lock:
            return self._snap

    # --- commands (any thread) ---------------------------------------------------------------------------------
    def engage(self, task: str, seed: int = 0) -> Future:
        """Build the task's env if needed, reset it to ``seed`` and start ticking (targets := the grippers)."""
        return self._submit(self._do_engage, task, int(seed))

    def disengage(self) -> Future:
        """Stop ticking (a recording in progress is stopped as by ``stop_recording``)."""
        return self._submit(self._do_disengage)

    def start_recording(self, reset: bool = True, seed: int | None = None) -> Future:
        """Start recording (``reset``: from the task's initial state at ``seed``, None: the engaged seed). Refused
        while a stopped recording is neither saved nor discarded."""
        return self._submit(self._do_start_recording, reset, seed)

    def stop_recording(self) -> Future:
        """Stop recording; the Future gives the segmenter's proposed ``SubtaskSpan``s (also in the snapshot)."""
        return self._submit(self._do_stop_recording, "stopped")

    def discard(self) -> Future:
        """Throw away the recording in progress or the stopped one (its ``.rrd`` too)."""
        return self._submit(self._do_discard)

    def set_target(self, arm: str, pos, rot=None) -> None:
        """The operator's gripper-site target for ``arm`` (pos [m], rot 3×3 or None: keep), applied next tick."""
        self._inputs.set_target(arm, pos, rot)

    def set_gripper(self, arm: str, opening: float) -> None:
        """Gripper command for ``arm``: 0 (closed) .. 1 (open), applied next tick."""
        self._inputs.set_gripper(arm, opening)

    def save(self, labels: list[str] | dict[int, str] | None = None) -> Future:
        """Save the stopped recording to the library with the proposed spans relabelled by ``labels`` (per span,
        in order, or {span index: label}; empty or missing: the proposed instruction). The Future gives a
        ``SaveResult``; on failure the recording stays pending (fix the cause and save again)."""
        with self._lock:
            if self._pending is None:
                raise TeleopError("nothing to save: record and stop a demonstration first")
            if self._saving:
                raise TeleopError("a save is already in progress")
            self._saving = True
            pending = self._pending
        self._publish(saving=True, message="saving…")
        return self._io.submit(self._do_save, pending, labels)

    def refresh_library_count(self) -> Future:
        """Read the library's committed counts into the snapshot (off the worker thread)."""
        return self._io.submit(self._do_count)

    def _submit(self, fn, *args) -> Future:
        if not self.running:
            raise RuntimeError("TeleopSession is not started")
        fut: Future = Future()
        self._cmds.put((fn, args, fut))
        return fut

    def _publish(self, **changes) -> TeleopSnapshot:
        with self._lock:
            self._snap = dataclasses.replace(self._snap, frame=self._snap.frame + 1, **changes)
            return self._snap

    # --- worker thread -----------------------------------------------------------------------------------------
    def _worker(self) -> None:
        period = 0.0 if not self.speed else 1.0 / (CONTROL_HZ * self.speed)
        next_tick = time.perf_counter()
        try:
            while True:
                if self._engaged:
                    try:
                        cmd = self._cmds.get(timeout=max(0.0, next_tick - time.perf_counter()))
                    except queue.Empty:
                        cmd = _TICK
                else:
                    cmd = self._cmds.get()
                    next_tick = time.perf_counter()
                if cmd is None:
                    break
                if cmd is _TICK:
                    self._tick()
                    # Late ticks are not made up in a burst: at most one period of catch-up.
                    next_tick = max(next_tick + period, time.perf_counter() - period)
                    continue
                fn, args, fut = cmd
                try:
                    fut.set_result(fn(*args))
                except Exception as e:  # report to the UI and the caller, keep serving
                    if not isinstance(e, TeleopError):
                        log.exception("teleop session: %s failed", fn.__name__)
                    self._publish(message=f"{type(e).__name__}: {e}" if not isinstance(e, TeleopError) else str(e))
                    fut.set_exception(e)
        finally:
            if self._rec is not None:
                self._rec.abort()
            self._rec = None
            if self._env is not None:
                self._env.close()
                self._env = None

    def _do_engage(self, task: str, seed: int) -> TeleopSnapshot:
        from sim import make_env
        from sim.teleop import TeleopController

        if self._rec is not None:
            self._abort_recording()
        self._publish(status="loading", task=task, seed=seed, error=None, message="")
        if self._env is None or self._env.task.name != task:
            if self._env is not None:
                self._env.close()
                self._env = None
            self._env = make_env(task, self.env_config)
            self._ctl = TeleopController(self._env.model, self.controller_config)
            self._model_id += 1
        self._reset(seed)
        self._engaged = True
        snap = self._publish(status="teleop", engaged=True)
        self.refresh_library_count()
        return snap

    def _reset(self, seed: int) -> None:
        env = self._env
        self._obs = env.reset(seed=seed)
        self._ctl.reset(env.state)
        self._inputs.clear()
        self._episode_id += 1
        self._tick_times.clear()
        self._publish(
            seed=seed, model_id=self._model_id, model=env.model, episode_id=self._episode_id, max_steps=0,
            instruction=env.instruction, subtasks=tuple(s.instruction for s in env.episode.subtasks),
            geom_rgba=env.model.geom_rgba.copy(), **self._state(env.info()),
        )

    def _do_disengage(self) -> TeleopSnapshot:
        if self._rec is not None:
            try:
                self._do_stop_recording("stopped (teleop ended)")
            except TeleopError:  # too short: already discarded and reported
                pass
        self._engaged = False
        return self._publish(status="ready" if self._env is not None else "idle", engaged=False, ticks_per_s=0.0)

    def _require_engaged(self) -> None:
        if not self._engaged or self._env is None:
            raise TeleopError("teleop is not engaged: start teleop first")

    def _do_start_recording(self, reset: bool, seed: int | None) -> TeleopSnapshot:
        self._require_engaged()
        if self._rec is not None:
            raise TeleopError("already recording")
        with self._lock:
            if self._pending is not None:
                raise TeleopError("save or discard the stopped recording first")
        env = self._env
        seed = self._snap.seed if seed is None or not reset else int(seed)
        if reset:
            self._reset(seed)
        recorder = open_recorder(self.recordings_dir, env, seed) if self.record_rrd else None
        self._rec = RecordingBuffer.for_env(env, seed, recorder)
        return self._publish(recording=True, frames=0, message="recording")

    def _do_stop_recording(self, outcome: str) -> list[SubtaskSpan]:
        rec = self._rec
        if rec is None:
            raise TeleopError("not recording")
        self._rec = None
        n = len(rec)
        need = max(self.min_frames, len(rec.templates))
        if n < need:
            rec.abort()
            self._publish(recording=False, frames=0, message=f"recording too short ({n} frames, need {need}); "
                                                             "discarded")
            raise TeleopError(f"recording too short: {n} frames, need at least {need}")
        path = rec.finish(outcome)
        spans = rec.propose()
        with self._lock:
            self._pending = (rec, spans, path)
            pid = self._snap.proposal_id + 1
        self._publish(recording=False, frames=n, proposal=tuple(spans), proposal_id=pid,
                      message=f"stopped: {n} frames, {len(spans)} subtasks proposed")
        return spans

    def _abort_recording(self) -> None:
        rec, self._rec = self._rec, None
        if rec is not None:
            rec.abort()

    def _do_discard(self) -> TeleopSnapshot:
        if self._rec is not None:
            self._abort_recording()
            return self._publish(recording=False, frames=0, message="recording discarded")
        with self._lock:
            if self._saving:
                raise TeleopError("a save is in progress")
            pending, self._pending = self._pending, None
        if pending is None:
            raise TeleopError("nothing to discard")
        if pending[2] is not None:
            Path(pending[2]).unlink(missing_ok=True)
        return self._publish(frames=0, proposal=(), message="recording discarded")

    def _tick(self) -> None:
        env, ctl = self._env, self._ctl
        t0 = time.perf_counter()
        try:
            self._inputs.apply(ctl)
            action = ctl.step(env.state)
            if self._rec is not None:
                self._rec.add(self._obs, action, env.info)
            self._obs, info = env.step(action)
        except Exception as e:  # a diverged physics step or a bad input: stop ticking, keep the frames so far
            log.exception("teleop tick failed")
            if self._rec is not None:
                try:
                    self._do_stop_recording(f"error: {type(e).__name__}")
                except TeleopError:
                    pass
            self._engaged = False
            self._publish(status="error", engaged=False, error=f"{type(e).__name__}: {e}",
                          message=f"teleop stopped: {type(e).__name__}: {e}")
            return
        if self._rec is not None:
            self._rec.success = bool(info["success"])
        self._tick_times.append(t0)
        del self._tick_times[:-CONTROL_HZ]
        span = self._tick_times[-1] - self._tick_times[0]
        rate = (len(self._tick_times) - 1) / span if span > 0 else 0.0
        changes = self._state(info)
        if self._rec is not None:
            changes["frames"] = len(self._rec)
        self._publish(ticks_per_s=rate, **changes)
        if self._rec is not None and len(self._rec) >= self.max_frames:
            self._do_stop_recording(f"frame limit ({self.max_frames})")

    def _state(self, info: dict) -> dict:
        return scene_state(self._env, self._ctl, self._obs, info)

    # --- library thread ----------------------------------------------------------------------------------------
    def library(self):
        """The library (opened on first use)."""
        with self._library_lock:
            if self._library is None:
                self._library = open_library(self._library_src, self.data_dir)
            return self._library

    def _do_count(self) -> tuple[int, int] | None:
        try:
            demos, episodes = self.library().counts()
        except Exception as e:
            log.exception("teleop session: could not read the library counts")
            self._publish(message=f"library unavailable: {type(e).__name__}: {e}")
            return None
        self._publish(library_demos=demos, library_episodes=episodes)
        return demos, episodes

    def _do_save(self, pending, labels) -> SaveResult:
        rec, spans, _ = pending
        try:
            result, episodes = save_recording(rec, spans, labels, self.library, self.to_microdemos)
        except Exception as e:
            with self._lock:
                self._saving = False
            self._publish(saving=False, message=f"save failed: {type(e).__name__}: {e}")
            raise
        with self._lock:
            self._saving = False
            if self._pending is pending:
                self._pending = None
        self._publish(saving=False, proposal=(), frames=0, last_saved=result, library_demos=result.library_demos,
                      library_episodes=episodes,
                      message=f"saved {result.episode_id}: {result.n_demos} micro-demos added")
        return result


__all__ = ["CONTROL_HZ", "TeleopSession"]

"""TeleopSession: one env driven by an operator's gripper targets (``sim.teleop``), a ``SessionWorker``.

The worker thread owns the env, the IK controller and the renderer; while engaged it ticks at ``CONTROL_HZ`` ×
``speed``, applying the operator's latest inputs (``inputs``) each tick. The frames of a recording go to a
``RecordingBuffer`` (``buffer``); Save runs ``save`` on a separate library thread, so the sim keeps ticking.
Engaging claims the sim from the session's owner (an expert run stops); disengaging releases it.
"""

from __future__ import annotations

import logging
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Callable

from backend.library.provider import LibraryProvider
from backend.library.schema import SubtaskSpan
from backend.runtime.errors import SessionError
from backend.runtime.recording import recordings_dir as default_recordings_dir
from backend.runtime.teleop.buffer import RecordingBuffer, open_recorder
from backend.runtime.teleop.errors import TeleopError
from backend.runtime.teleop.inputs import OperatorInputs
from backend.runtime.teleop.save import save_recording
from backend.runtime.teleop.snapshot import SaveResult, TeleopSnapshot, arm_views
from backend.runtime.worker import SessionWorker

log = logging.getLogger(__name__)


class TeleopSession(SessionWorker):
    """Args:
    env_config: a ``sim.EnvConfig`` (None: the default, three cameras rendered every tick).
    speed: ticks run at ``speed`` × real time at most (None: as fast as the machine allows).
    recordings_dir: where each recording's ``.rrd`` goes (None: ``$ICIVLA_DATA_DIR/recordings`` or ./data/...).
    record_rrd: write the ``.rrd`` files.
    library: a ``backend.library.Library``, a callable returning one (e.g. a shared ``LibraryProvider``; opened on
        first use), or None: a ``Library`` in ``data_dir``.
    data_dir: the library's data dir when ``library`` is None (None: ``$ICIVLA_DATA_DIR`` or ./data).
    to_microdemos: episode → micro-demos (None: the library's default builder, from the training split's
        statistics in the data dir).
    max_frames: a recording stops by itself after this many ticks (memory: ~80 kB a tick at the default sizes).
    min_frames: a shorter recording is refused at Stop (too short to segment).
    controller_config: a ``sim.teleop.TeleopConfig``.
    """

    name = "teleop"
    snapshot_type = TeleopSnapshot

    def __init__(self, env_config=None, speed: float | None = 1.0, recordings_dir: str | Path | None = None,
                 record_rrd: bool = True, library=None, data_dir: str | Path | None = None,
                 to_microdemos: Callable | None = None, max_frames: int = 3000, min_frames: int = 10,
                 controller_config=None):
        if max_frames < min_frames or min_frames < 1:
            raise ValueError(f"need 1 <= min_frames <= max_frames, got {min_frames}, {max_frames}")
        self.max_frames, self.min_frames = int(max_frames), int(min_frames)
        super().__init__(env_config, speed)
        self.recordings_dir = Path(recordings_dir) if recordings_dir else default_recordings_dir()
        self.record_rrd = record_rrd
        self.to_microdemos = to_microdemos
        self.controller_config = controller_config
        self.library = LibraryProvider(library, data_dir)  # the library (opened on first use)
        self._io = ThreadPoolExecutor(max_workers=1, thread_name_prefix="teleop-library")
        self._inputs = OperatorInputs()  # applied each tick
        # Worker-thread state.
        self._ctl = None
        self._rec: RecordingBuffer | None = None
        # Pending (stopped, unsaved) recording; guarded by _lock.
        self._pending: tuple[RecordingBuffer, list[SubtaskSpan], Path | None] | None = None
        self._saving = False

    def initial_snapshot(self) -> TeleopSnapshot:
        return TeleopSnapshot(session=self.name, max_frames=self.max_frames)

    def stop(self, timeout: float = 10.0) -> None:
        """End the worker thread (a recording in progress is aborted), close the env and the library thread."""
        super().stop(timeout)
        self._io.shutdown(wait=True)

    # --- commands (any thread) ---------------------------------------------------------------------------------
    def engage(self, task: str, seed: int = 0) -> Future:
        """Claim the sim, build the task's env if needed, reset it to ``seed`` and start ticking (targets := the
        grippers)."""
        self.claim()
        return self.submit(self._do_engage, task, int(seed))

    def disengage(self) -> Future:
        """Stop ticking (a recording in progress is stopped as by ``stop_recording``) and release the sim."""
        return self.submit(self._do_disengage)

    def yield_sim(self) -> None:
        if self.running:  # also when an engage is still queued: it must not start ticking after the claim
            self.disengage()

    def start_recording(self, reset: bool = True, seed: int | None = None) -> Future:
        """Start recording (``reset``: from the task's initial state at ``seed``, None: the engaged seed). Refused
        while a stopped recording is neither saved nor discarded."""
        return self.submit(self._do_start_recording, reset, seed)

    def stop_recording(self) -> Future:
        """Stop recording; the Future gives the segmenter's proposed ``SubtaskSpan``s (also in the snapshot)."""
        return self.submit(self._do_stop_recording, "stopped")

    def discard(self) -> Future:
        """Throw away the recording in progress or the stopped one (its ``.rrd`` too)."""
        return self.submit(self._do_discard)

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
        self.publish(saving=True, message="saving…")
        return self._io.submit(self._do_save, pending, labels)

    def refresh_library_count(self) -> Future:
        """Read the library's committed counts into the snapshot (off the worker thread)."""
        return self._io.submit(self._do_count)

    # --- worker thread -----------------------------------------------------------------------------------------
    def on_env_built(self, env) -> None:
        from sim.teleop import TeleopController

        self._ctl = TeleopController(env.model, self.controller_config)

    def command_failed(self, e: Exception) -> None:
        if not isinstance(e, SessionError):
            log.exception("teleop session: a command failed")
        self.publish(message=str(e) if isinstance(e, SessionError) else f"{type(e).__name__}: {e}")

    def on_exit(self) -> None:
        self._abort_recording()

    def on_reset(self, env) -> None:
        self._ctl.reset(env.state)  # targets jump back to the grippers
        self._inputs.clear()

    def scene_state(self, info: dict) -> dict:
        return super().scene_state(info) | {"arms": arm_views(self.env, self._ctl)}

    def _do_engage(self, task: str, seed: int) -> TeleopSnapshot:
        self._abort_recording()
        self.publish(status="loading", task=task, seed=seed, error=None, message="")
        try:
            self.build_env(task)
        except Exception:
            self.release()
            raise
        self.reset_env(seed, max_steps=0)
        self.start_ticking()
        snap = self.publish(status="teleop", engaged=True)
        self.refresh_library_count()
        return snap

    def _do_disengage(self) -> TeleopSnapshot:
        if self._rec is not None:
            try:
                self._do_stop_recording("stopped (teleop ended)")
            except TeleopError:  # too short: already discarded and reported
                pass
        self.stop_ticking()
        self.release()
        return self.publish(status="ready" if self.env is not None else "idle", engaged=False, ticks_per_s=0.0)

    def _require_engaged(self) -> None:
        if not self.ticking or self.env is None:
            raise TeleopError("teleop is not engaged: start teleop first")

    def _do_start_recording(self, reset: bool, seed: int | None) -> TeleopSnapshot:
        self._require_engaged()
        if self._rec is not None:
            raise TeleopError("already recording")
        with self._lock:
            if self._pending is not None:
                raise TeleopError("save or discard the stopped recording first")
        seed = self.snapshot().seed if seed is None or not reset else int(seed)
        if reset:
            self.reset_env(seed, max_steps=0)
        recorder = open_recorder(self.recordings_dir, self.env, seed) if self.record_rrd else None
        self._rec = RecordingBuffer.for_env(self.env, seed, recorder)
        return self.publish(recording=True, frames=0, message="recording")

    def _do_stop_recording(self, outcome: str) -> list[SubtaskSpan]:
        rec = self._rec
        if rec is None:
            raise TeleopError("not recording")
        self._rec = None
        n = len(rec)
        need = max(self.min_frames, len(rec.templates))
        if n < need:
            rec.abort()
            self.publish(recording=False, frames=0, message=f"recording too short ({n} frames, need {need}); "
                                                            "discarded")
            raise TeleopError(f"recording too short: {n} frames, need at least {need}")
        path = rec.finish(outcome)
        spans = rec.propose()
        with self._lock:
            self._pending = (rec, spans, path)
            pid = self._snap.proposal_id + 1
        self.publish(recording=False, frames=n, proposal=tuple(spans), proposal_id=pid,
                     message=f"stopped: {n} frames, {len(spans)} subtasks proposed")
        return spans

    def _abort_recording(self) -> None:
        rec, self._rec = self._rec, None
        if rec is not None:
            rec.abort()

    def _do_discard(self) -> TeleopSnapshot:
        if self._rec is not None:
            self._abort_recording()
            return self.publish(recording=False, frames=0, message="recording discarded")
        with self._lock:
            if self._saving:
                raise TeleopError("a save is in progress")
            pending, self._pending = self._pending, None
        if pending is None:
            raise TeleopError("nothing to discard")
        if pending[2] is not None:
            Path(pending[2]).unlink(missing_ok=True)
        return self.publish(frames=0, proposal=(), message="recording discarded")

    def tick(self) -> None:
        env, ctl = self.env, self._ctl
        self._inputs.apply(ctl)
        action = ctl.step(env.state)
        if self._rec is not None:
            self._rec.add(self.obs, action, env.info)
        self.obs, info = env.step(action)
        changes = self.scene_state(info)
        if self._rec is not None:
            self._rec.success = bool(info["success"])
            changes["frames"] = len(self._rec)
        self.publish(ticks_per_s=self.tick_rate, **changes)
        if self._rec is not None and len(self._rec) >= self.max_frames:
            self._do_stop_recording(f"frame limit ({self.max_frames})")

    def tick_failed(self, e: Exception) -> None:
        """A diverged physics step or a bad input: stop ticking, keep the frames recorded so far."""
        log.exception("teleop tick failed")
        if self._rec is not None:
            try:
                self._do_stop_recording(f"error: {type(e).__name__}")
            except TeleopError:
                pass
        self.stop_ticking()
        self.release()
        self.publish(status="error", engaged=False, error=f"{type(e).__name__}: {e}",
                     message=f"teleop stopped: {type(e).__name__}: {e}")

    # --- library thread ----------------------------------------------------------------------------------------
    def _do_count(self) -> tuple[int, int] | None:
        try:
            demos, episodes = self.library().counts()
        except Exception as e:
            log.exception("teleop session: could not read the library counts")
            self.publish(message=f"library unavailable: {type(e).__name__}: {e}")
            return None
        self.publish(library_demos=demos, library_episodes=episodes)
        return demos, episodes

    def _do_save(self, pending, labels) -> SaveResult:
        rec, spans, _ = pending
        try:
            result, episodes = save_recording(rec, spans, labels, self.library, self.to_microdemos)
        except Exception as e:
            with self._lock:
                self._saving = False
            self.publish(saving=False, message=f"save failed: {type(e).__name__}: {e}")
            raise
        with self._lock:
            self._saving = False
            if self._pending is pending:
                self._pending = None
        self.publish(saving=False, proposal=(), frames=0, last_saved=result, library_demos=result.library_demos,
                     library_episodes=episodes,
                     message=f"saved {result.episode_id}: {result.n_demos} micro-demos added")
        return result


__all__ = ["TeleopSession"]

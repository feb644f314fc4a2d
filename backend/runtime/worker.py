"""SessionWorker: one thread that owns one simulated env, runs commands sent from any thread, ticks at the control
rate while asked to, and publishes an immutable ``Snapshot`` after every change.

    class Session(SessionWorker):
        def tick(self):                                   # every 1 / (CONTROL_HZ × speed) s while ticking
            self.obs, info = self.env.step(action)
            self.publish(ticks_per_s=self.tick_rate, **self.scene_state(info))

    s = Session().start()
    s.submit(fn, *args)        # → Future: fn(*args) runs on the worker thread (a Future it returns is chained)
    s.snapshot()               # the latest Snapshot (thread-safe)
    s.stop()

All MuJoCo and rendering work happens on the worker thread (an EGL context is bound to the thread using it). On the
worker thread, a command or a tick may call ``build_env`` (a new env for a task, closing the old one), ``reset_env``
(reset to a seed and publish the reset state), ``start_ticking`` / ``stop_ticking`` and ``publish``. Commands run
between ticks in the order they were sent; a command whose Future was cancelled before it started is skipped. Late
ticks are not made up in a burst: at most one period of catch-up.

A session that belongs to a ``SessionOwner`` calls ``claim()`` before it starts driving its env and ``release()`` when
it stops; the owner asks the other sessions to ``yield_sim()``, so one session at a time drives the robot.
"""

from __future__ import annotations

import dataclasses
import itertools
import logging
import queue
import threading
import time
from collections import deque
from concurrent.futures import CancelledError, Future

from backend.runtime.errors import SessionError
from backend.runtime.snapshot import Snapshot
from sim.constants import CONTROL_HZ

log = logging.getLogger(__name__)
_TICK = object()  # the queue's "no command before the next tick" marker
_model_ids = itertools.count(1)  # process-wide: two sessions' envs never share a model id


class SessionWorker:
    """Args:
    env_config: a ``sim.EnvConfig`` for the env (None: the default).
    speed: ticks run at ``speed`` × ``CONTROL_HZ`` at most (None or 0: as fast as the machine allows); read at every
        tick, so it may be changed while ticking.
    """

    name = "session"  # the snapshot's ``session``, the thread's name, the owner's key
    snapshot_type = Snapshot

    def __init__(self, env_config=None, speed: float | None = 1.0):
        self.env_config = env_config
        self.speed = speed
        self.owner = None  # the SessionOwner this session belongs to, if any (set by the owner)
        self._cmds: queue.Queue = queue.Queue()
        self._lock = threading.Lock()
        self._snap = self.initial_snapshot()
        self._thread: threading.Thread | None = None
        self._tick_times: deque[float] = deque(maxlen=CONTROL_HZ)
        # Worker-thread state.
        self.env = None
        self.obs = None  # the observation after the last reset or tick
        self.ticking = False
        self._model_id = 0
        self._episode_id = 0

    def initial_snapshot(self) -> Snapshot:
        return self.snapshot_type(session=self.name)

    # --- lifecycle (any thread) --------------------------------------------------------------------------------
    def start(self):
        if self._thread is None:
            self._thread = threading.Thread(target=self._loop, name=f"{self.name}-session", daemon=True)
            self._thread.start()
        return self

    def stop(self, timeout: float = 10.0) -> None:
        """End the worker thread after the command in progress (``on_exit`` runs there, then the env is closed)."""
        if self._thread is None:
            return
        self._cmds.put(None)
        self._thread.join(timeout)
        if self._thread.is_alive():
            log.warning("%s session thread did not stop within %.1f s", self.name, timeout)
        self._thread = None

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def snapshot(self) -> Snapshot:
        with self._lock:
            return self._snap

    def submit(self, fn, *args) -> Future:
        """Run ``fn(*args)`` on the worker thread; the Future gives its result (if ``fn`` returns a Future, that
        one's result) or its exception."""
        if not self.running:
            raise RuntimeError(f"{type(self).__name__} is not started")
        fut: Future = Future()
        self._cmds.put((fn, args, fut))
        return fut

    def publish(self, **changes) -> Snapshot:
        """Replace the snapshot by one with ``changes`` (and the next ``frame``); any thread."""
        with self._lock:
            self._snap = dataclasses.replace(self._snap, frame=self._snap.frame + 1, **changes)
            return self._snap

    # --- the owner ---------------------------------------------------------------------------------------------
    def claim(self) -> None:
        """Become the live session of the owner (the others yield the sim); without an owner, nothing."""
        if self.owner is not None:
            self.owner.claim(self)

    def release(self) -> None:
        """Stop being the owner's live session (it shows its default session again)."""
        if self.owner is not None:
            self.owner.release(self)

    def yield_sim(self) -> None:
        """Another session takes the sim: stop driving the env (any thread; must not block on this worker)."""

    # --- hooks (worker thread) ---------------------------------------------------------------------------------
    def tick(self) -> None:
        """One control step while ticking."""
        raise NotImplementedError

    def on_env_built(self, env) -> None:
        """A new env was built for a task (e.g. make a controller for its model)."""

    def on_reset(self, env) -> None:
        """The env was just reset, before the reset state is published (e.g. reset a controller)."""

    def command_failed(self, e: Exception) -> None:
        """A command raised ``e`` (the caller gets it through its Future too): report it in the snapshot."""
        if isinstance(e, SessionError):
            self.publish(error=str(e))
            return
        log.exception("%s session: a command failed", self.name)
        self.publish(status="error", error=f"{type(e).__name__}: {e}")

    def tick_failed(self, e: Exception) -> None:
        """A tick raised ``e`` (a diverged physics step, a bad action): stop ticking and report it."""
        log.exception("%s session: a tick failed", self.name)
        self.stop_ticking()
        self.publish(status="error", error=f"{type(e).__name__}: {e}")

    def on_exit(self) -> None:
        """The worker thread is ending (before the env is closed)."""

    # --- helpers (worker thread) -------------------------------------------------------------------------------
    def build_env(self, task: str):
        """The env for ``task``: the current one if it already is, else a new one (the old one is closed)."""
        from sim import make_env

        if self.env is None or self.env.task.name != task:
            if self.env is not None:
                self.env.close()
                self.env = None
            self.env = make_env(task, self.env_config)
            self._model_id = next(_model_ids)
            self.on_env_built(self.env)
        return self.env

    def reset_env(self, seed: int, **fields) -> Snapshot:
        """Reset the env to ``seed`` and publish the reset state (the new model, colours and episode) with
        ``fields``."""
        env = self.env
        self.obs = env.reset(seed=seed)
        self._episode_id += 1
        self._tick_times.clear()
        self.on_reset(env)
        return self.publish(
            seed=seed, model_id=self._model_id, model=env.model, episode_id=self._episode_id,
            instruction=env.instruction, subtasks=tuple(s.instruction for s in env.episode.subtasks),
            geom_rgba=env.model.geom_rgba.copy(), ticks_per_s=0.0, **self.scene_state(env.info()), **fields,
        )

    def scene_state(self, info: dict) -> dict:
        """The snapshot fields of one step: progress from ``info``, the cameras of ``self.obs``, the body poses
        (a session may add its own)."""
        d = self.env.data
        return {
            "step": info["step"], "subtask_index": info["subtask_index"], "success": bool(info["success"]),
            "failure": info["failure"], "images": dict(self.obs.images), "body_pos": d.xpos.copy(),
            "body_quat": d.xquat.copy(),
        }

    def start_ticking(self) -> None:
        self.ticking = True

    def stop_ticking(self) -> None:
        self.ticking = False

    @property
    def tick_rate(self) -> float:
        """Ticks per second over the last ``CONTROL_HZ`` ticks (0 before two)."""
        t = self._tick_times
        span = t[-1] - t[0] if len(t) > 1 else 0.0
        return (len(t) - 1) / span if span > 0 else 0.0

    @property
    def period(self) -> float:
        return 1.0 / (CONTROL_HZ * self.speed) if self.speed else 0.0

    # --- the thread --------------------------------------------------------------------------------------------
    def _loop(self) -> None:
        next_tick = time.perf_counter()
        try:
            while True:
                if self.ticking:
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
                    period = self.period
                    next_tick = max(next_tick + period, time.perf_counter() - period)
                else:
                    self._execute(*cmd)
        finally:
            try:
                self.on_exit()
            finally:
                if self.env is not None:
                    self.env.close()
                    self.env = None

    def _tick(self) -> None:
        self._tick_times.append(time.perf_counter())
        try:
            self.tick()
        except Exception as e:
            self.tick_failed(e)

    def _execute(self, fn, args, fut: Future) -> None:
        if not fut.set_running_or_notify_cancel():  # cancelled while queued
            return
        try:
            result = fn(*args)
        except Exception as e:  # report to the UI and the caller, keep serving
            self.command_failed(e)
            fut.set_exception(e)
            return
        if isinstance(result, Future):
            result.add_done_callback(lambda done: _copy_outcome(done, fut))
        else:
            fut.set_result(result)


def _copy_outcome(src: Future, dst: Future) -> None:
    if src.cancelled():
        dst.set_exception(CancelledError())
    elif src.exception() is not None:
        dst.set_exception(src.exception())
    else:
        dst.set_result(src.result())


__all__ = ["SessionWorker"]

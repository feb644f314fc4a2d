"""RunManager: instruction-driven rollouts on the workbench's ``PolicyRolloutSession`` — the one object the API and
the Instruct panel both talk to, so every client sees the same run.

    manager = RunManager(session, policies=lambda: load_policies("data"), library=provider).load_async()
    state = manager.start("pick up the cube and lift it", n_context=3)     # RunState, status "queued"
    manager.get(state.id).references, manager.get(state.id).events          # live, from the session's snapshot
    manager.stop(state.id); manager.recording(state.id)                     # the .rrd once the run has ended

A run: the planner maps the free text to a task and its ordered subtasks (``models.planner``; text that maps to no
known task or library episode raises ``UnknownInstructionError`` and nothing runs). The scene is the plan's task; with
no seed given, the first candidate seed (the evaluation partition's, never recorded into the library) whose episode
has exactly the plan's subtasks once the planner is told what the scene fixes (``slot_hints``: which arm is on which
side, the cube's colour), so the scene is what the words asked for. The policy is given the scene's own global
instruction (the planned task's template) and the subtasks advance as ``RolloutConfig.tracker`` says: by the
simulator's predicates (every state then says ``oracle_subtask``) or by the learned visual planner. Only one run
drives the robot: a new run, Run expert or
Start teleop stops the one in progress (it ends "stopped").
"""

from __future__ import annotations

import itertools
import logging
import threading
import time
from collections import OrderedDict
from concurrent.futures import Future
from dataclasses import dataclass, replace
from pathlib import Path

from backend.runtime.rollout.config import RolloutConfig
from backend.runtime.rollout.rollout import Rollout
from backend.runtime.rollout.session import PolicyRolloutSession, PolicySnapshot, RolloutOrder
from backend.runtime.rollout.tracker import make_tracker
from backend.runtime.runs.errors import RunNotFound, RunsUnavailable
from backend.runtime.runs.policies import PolicyChoice
from backend.runtime.runs.run_view import run_state
from backend.runtime.runs.state import FAILED, STOPPED, RunPlan, RunState

log = logging.getLogger(__name__)

MAX_N_CONTEXT = 5
LOADING = "the policy is still loading (a few seconds; the library's windows are read once)"


def default_planner(text: str, episodes, hints=None):
    from models.planner.instruction import plan_instruction

    return plan_instruction(text, episodes, hints=hints)


def default_hints(task: str, params) -> dict:
    from models.planner.families import slot_hints

    return slot_hints(task, params)


def default_library_episodes(library) -> list:
    from models.planner.library_sources import library_sources

    return library_sources(library)


def default_seeds(n: int = 64) -> tuple[int, ...]:
    from backend.library.partitions import EVALUATION, partition_seeds

    return tuple(partition_seeds(EVALUATION, n))


@dataclass
class _Run:
    id: str
    instruction: str
    plan: RunPlan
    task: str
    choice: PolicyChoice
    n_context: int
    created: float
    plan_matches: bool | None = None
    future: Future | None = None
    final: RunState | None = None
    recording: Path | None = None


class RunManager:
    """Args:
    session: the ``PolicyRolloutSession`` the runs drive (one of the workbench's ``SessionOwner`` sessions).
    policies: a list of ``PolicyChoice`` (the first is the default), or a callable returning one (called by
        ``load``; a FileNotFoundError there means nothing to serve, and the UI says why).
    library: a ``Library`` or a callable returning one: the planner reads its episodes (a task first seen through
        teleoperated demos plans from its nearest episode). None: family plans only.
    config: the base ``RolloutConfig`` (``n_context`` and ``max_steps`` are set per run).
    seeds: candidate seeds when a run gives none (None: the evaluation partition's first 64).
    planner / hints / library_episodes: the planner's three calls (tests may swap them; defaults: ``models.planner``).
    max_runs: finished runs kept (older ones are forgotten; their recordings stay on disk).
    """

    def __init__(self, session: PolicyRolloutSession, policies, library=None, config: RolloutConfig | None = None,
                 seeds=None, planner=default_planner, hints=default_hints,
                 library_episodes=default_library_episodes, max_runs: int = 100):
        self.session = session
        self._policies_src = policies
        self._choices: list[PolicyChoice] | None = None if callable(policies) else list(policies)
        self._library = library
        self.config = config or RolloutConfig()
        self.seeds = tuple(seeds) if seeds is not None else default_seeds()
        self.planner, self.hints, self.library_episodes = planner, hints, library_episodes
        self.max_runs = max_runs
        self.error: str | None = None
        self._loaded = threading.Event()
        if self._choices is not None:
            self._loaded.set()
        self._load_lock = threading.Lock()
        self._lock = threading.RLock()
        self._runs: OrderedDict[str, _Run] = OrderedDict()
        self._ids = itertools.count(1)

    # --- policies ----------------------------------------------------------------------------------------------
    def load(self) -> "RunManager":
        """Load the policies now (blocking; once). A failure is kept in ``error`` and every run is refused."""
        with self._load_lock:
            if self._loaded.is_set():
                return self
            try:
                choices = list(self._policies_src())
                if not choices:
                    raise FileNotFoundError("no policy to serve")
                self._choices, self.error = choices, None
            except Exception as e:  # shown in the UI and the 409s; the workbench keeps running
                log.exception("runs: could not load a policy")
                self.error = f"no policy: {e}"
            finally:
                self._loaded.set()
        return self

    def load_async(self) -> "RunManager":
        threading.Thread(target=self.load, name="runs-policy-load", daemon=True).start()
        return self

    @property
    def loaded(self) -> bool:
        return self._choices is not None

    def choices(self, timeout: float = 0.0) -> list[PolicyChoice]:
        """The loaded policies (waiting up to ``timeout`` s for a load in progress); RunsUnavailable otherwise."""
        if not self._loaded.wait(timeout):
            raise RunsUnavailable(LOADING)
        if self._choices is None:
            raise RunsUnavailable(self.error or "no policy loaded")
        return self._choices

    def status(self) -> dict:
        """{ready, message, policies: [{name, description, learned}], default} for the UI and the API."""
        if not self._loaded.is_set():
            return {"ready": False, "message": LOADING, "policies": [], "default": None}
        if self._choices is None:
            return {"ready": False, "message": self.error or "no policy loaded", "policies": [], "default": None}
        pols = [{"name": c.name, "description": c.description, "learned": c.learned} for c in self._choices]
        first = self._choices[0]
        return {"ready": True, "message": f"policy: {first.name} — {first.description}", "policies": pols,
                "default": first.name}

    def _choice(self, name: str | None, timeout: float) -> PolicyChoice:
        choices = self.choices(timeout)
        if name is None:
            return choices[0]
        for c in choices:
            if c.name == name:
                return c
        raise ValueError(f"policy {name!r} is not loaded; loaded: {[c.name for c in choices]}")

    def _library_episodes(self) -> list:
        if self._library is None:
            return []
        try:
            lib = self._library() if callable(self._library) else self._library
            return list(self.library_episodes(lib))
        except Exception:  # the library unreadable: family plans still work
            log.exception("runs: could not read the library's episodes for the planner")
            return []

    # --- runs --------------------------------------------------------------------------------------------------
    def plan(self, instruction: str, hints=None):
        """The planner's ``Plan`` for ``instruction`` (``UnknownInstructionError`` when it maps to nothing)."""
        return self.planner(instruction, self._library_episodes(), hints)

    def start(self, instruction: str, task: str | None = None, seed: int | None = None, n_context: int = 3,
              policy: str | None = None, max_steps: int | None = None, load_timeout: float = 0.0) -> RunState:
        """Plan ``instruction`` and start its run (stopping the run in progress). Raises the planner's
        ``UnknownInstructionError`` (nothing runs), ValueError for a bad argument, RunsUnavailable with no policy.
        Without ``policy`` the default runs it, unless the plan's subtasks hold words its vocabulary lacks (a task it
        was never trained on): then the first loaded policy that knows them does (nearest-neighbour replay)."""
        from sim.tasks import REGISTRY

        if not 0 <= int(n_context) <= MAX_N_CONTEXT:
            raise ValueError(f"n_context must be in 0..{MAX_N_CONTEXT}, got {n_context}")
        cfg = replace(self.config, n_context=int(n_context), max_steps=max_steps or self.config.max_steps)
        if task is not None and task not in REGISTRY:
            raise ValueError(f"unknown task {task!r}; known: {sorted(REGISTRY)}")
        choice = self._choice(policy, load_timeout)
        episodes = self._library_episodes()
        plan = self.planner(instruction, episodes, None)
        planned = plan.task or getattr(plan, "library_task", None)
        if task is not None and planned is not None and planned != task:
            raise ValueError(f"the instruction plans a {planned} task, not the {task} scene asked for "
                             f"(leave the scene empty to use {planned})")
        scene = task or planned
        if scene not in REGISTRY:
            raise ValueError(f"the plan (from {plan.source} {plan.matched!r}) names no scene this workbench can build"
                             f" ({scene!r}); choose a task scene")
        slots = tuple((getattr(plan, "slots", None) or {}).values())
        unknown = choice.unknown_words(plan.subtasks, slots) if policy is None else []
        if unknown:  # the default policy never saw this task
            fallback = next((c for c in self.choices() if not c.unknown_words(plan.subtasks, slots)), None)
            if fallback is not None:
                log.info("policy %s lacks the words %s of the plan; %s runs it", choice.name, unknown, fallback.name)
                choice = fallback
        with self._lock:
            run = _Run(f"run-{next(self._ids)}", instruction, RunPlan.of(plan), scene, choice, int(n_context),
                       time.time())
            self._runs[run.id] = run
            self._forget_old()

        def replan(episode):
            try:
                return self.planner(instruction, episodes, self.hints(scene, episode.params))
            except ValueError:
                return None

        def fits(episode) -> bool:
            p = replan(episode)
            return p is not None and list(p.subtasks) == [s.instruction for s in episode.subtasks]

        def on_episode(episode) -> dict:
            p = replan(episode) or plan
            with self._lock:
                run.plan = RunPlan.of(p)
                run.plan_matches = list(p.subtasks) == [s.instruction for s in episode.subtasks]
            return {"operator instruction": instruction, "plan source": f"{p.source} ({p.matched}, score "
                    f"{p.score:.2f})", "planned subtasks": list(p.subtasks),
                    "scene instruction (given to the policy)": episode.instruction,
                    "scene subtasks (tracked by the " + ("oracle" if cfg.tracker == "oracle" else "visual planner") + ")":
                        [s.instruction for s in episode.subtasks]}

        order = RolloutOrder(lambda: Rollout(choice.policy, choice.context, make_tracker(cfg), cfg, audit=choice.audit),
                             scene, seed, self.seeds, fits, on_episode, None, run.id)
        run.future = self.session.start_rollout(order)
        run.future.add_done_callback(lambda f, run=run: self._finish(run, f))
        return self.get(run.id)

    def _forget_old(self) -> None:
        ended = [r for r in self._runs.values() if r.final is not None]
        for r in ended[: max(0, len(self._runs) - self.max_runs)]:
            self._runs.pop(r.id, None)

    def _get_run(self, run_id: str) -> _Run:
        with self._lock:
            run = self._runs.get(run_id)
        if run is None:
            raise RunNotFound(f"no run {run_id!r}")
        return run

    def get(self, run_id: str) -> RunState:
        run = self._get_run(run_id)
        if run.final is not None:
            return run.final
        s = self.session.snapshot()
        if isinstance(s, PolicySnapshot) and s.run_id == run.id:
            return self._state(run, s)
        return self._state(run, None)

    def list(self) -> list[RunState]:
        """Every kept run, newest first."""
        with self._lock:
            ids = list(self._runs)
        out = []
        for i in reversed(ids):
            try:
                out.append(self.get(i))
            except RunNotFound:
                pass
        return out

    def latest(self) -> RunState | None:
        with self._lock:
            last = next(reversed(self._runs), None)
        return None if last is None else self.get(last)

    def stop(self, run_id: str, timeout: float = 10.0) -> RunState:
        """Stop the run (nothing when it has ended); waits up to ``timeout`` s for it to end."""
        run = self._get_run(run_id)
        if run.final is None and run.future is not None:
            s = self.session.snapshot()
            if not run.future.cancel() and getattr(s, "run_id", None) == run.id:
                self.session.stop_run()
            deadline = time.monotonic() + timeout
            try:
                run.future.exception(timeout=timeout)
            except Exception:  # cancelled or still running: the state says which
                pass
            # the future's waiters wake before its done-callback (``_finish``) has frozen the state and closed the
            # .rrd: wait for that too, so the answer to a stop is the final state
            while run.final is None and run.future.done() and time.monotonic() < deadline:
                time.sleep(0.01)
        return self.get(run_id)

    def recording(self, run_id: str) -> Path | None:
        """The run's .rrd once it has ended and the file is complete (None before)."""
        run = self._get_run(run_id)
        if run.final is None or run.recording is None or not run.recording.is_file():
            return None
        return run.recording

    def wait(self, run_id: str, timeout: float = 60.0) -> RunState:
        """Block until the run has ended (TimeoutError after ``timeout`` s)."""
        run = self._get_run(run_id)
        deadline = time.monotonic() + timeout
        while run.final is None:
            if time.monotonic() > deadline:
                raise TimeoutError(f"run {run_id} did not end within {timeout} s")
            time.sleep(0.02)
        return run.final

    def stop_all(self) -> None:
        with self._lock:
            runs = [r for r in self._runs.values() if r.final is None]
        for r in runs:
            self.stop(r.id, timeout=5.0)

    # --- states ------------------------------------------------------------------------------------------------
    def _finish(self, run: _Run, fut: Future) -> None:
        """The session's run ended (worker thread): freeze the state."""
        s = self.session.snapshot()
        mine = isinstance(s, PolicySnapshot) and s.run_id == run.id
        if fut.cancelled():
            state = replace(self._state(run, None), status=STOPPED,
                            message="stopped before it started (another run or session took the robot)")
        elif fut.exception() is not None:
            e = fut.exception()
            state = replace(self._state(run, s if mine else None), status=FAILED,
                            message=f"failed: {type(e).__name__}: {e}")
        else:
            result = fut.result()
            state = self._state(run, result if isinstance(result, PolicySnapshot) else s)
        if mine and s.recording:
            run.recording = Path(s.recording)
        state = replace(state, ended=time.time(), rrd_ready=run.recording is not None and run.recording.is_file())
        with self._lock:
            run.final = state

    def _state(self, run: _Run, s: PolicySnapshot | None) -> RunState:
        return run_state(run, s, oracle=self.config.tracker == "oracle")


__all__ = ["MAX_N_CONTEXT", "RunManager", "default_planner"]

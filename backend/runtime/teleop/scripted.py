"""A scripted operator: records a demonstration through a ``TeleopSession``'s own API — engage, start recording, a
gripper target and a gripper command every tick, stop (the segmenter proposes the spans), Save (labels, micro-demos,
embed-on-insert) — with a scripted expert's targets instead of a person's gizmo drags.

    session = TeleopSession(EnvConfig(), speed=1.0, library=lib).start()
    demo = ScriptedOperator(session).record("SortCubesSwapped", seed=290000)
    demo.episode_id, demo.spans, demo.success            # the saved teleop episode (None when not saved)

Each tick the operator looks at the scene — on the session's worker thread, between two ticks (``submit``), as a
person watches the 3D view — and its expert (``sim.experts``, closed loop on the live state) turns it into the
gripper poses and openings it then sends with ``set_target`` / ``set_gripper``; the session's own IK controller
drives the arms there, and what is recorded is what the session recorded (``source="teleop"``). A demonstration
that fails (the task not done, or a subtask done out of order) is discarded, not saved.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

from backend.runtime.teleop.errors import TeleopError
from backend.runtime.teleop.save import relabel


@dataclass
class TeleopDemo:
    """Args:
    task, seed: what was demonstrated.
    episode_id: the library's id of the saved episode (None: not saved; ``failure`` says why).
    frames: ticks recorded. success: the task succeeded during the recording.
    spans: the segmenter's proposed subtask spans as saved: [{name, instruction, start, end}].
    n_demos: micro-demos the Save added. wall_s: seconds from engage to saved.
    """

    task: str
    seed: int
    episode_id: str | None = None
    frames: int = 0
    success: bool = False
    spans: list[dict] = field(default_factory=list)
    n_demos: int = 0
    failure: str | None = None
    wall_s: float = 0.0


class ScriptedOperator:
    """Args:
    session: a started ``TeleopSession`` (its library is where Save adds the episode).
    settle_ticks: ticks recorded after the task succeeded (the operator lets go before pressing Stop).
    timeout: seconds any one session command may take (engage builds the scene: the longest).
    """

    def __init__(self, session, settle_ticks: int = 10, timeout: float = 300.0):
        self.session, self.settle_ticks, self.timeout = session, int(settle_ticks), float(timeout)

    def record(self, task: str, seed: int, labels=None, max_ticks: int | None = None) -> TeleopDemo:
        """Demonstrate ``task`` from ``seed`` and Save it (``labels``: the operator's labels for the proposed spans;
        None keeps the segmenter's, which come from the task's subtask templates)."""
        from sim.experts import make_expert

        s, t0 = self.session, time.perf_counter()
        demo = TeleopDemo(task, int(seed))
        s.engage(task, seed).result(timeout=self.timeout)
        try:
            s.start_recording(reset=True, seed=seed).result(timeout=self.timeout)
            expert = s.submit(lambda: make_expert(s.env)).result(timeout=self.timeout)
            limit = int(max_ticks or s.submit(lambda: s.env.task.max_steps).result(timeout=self.timeout))
            demo.success, demo.failure = self._drive(expert, limit)
            spans = s.stop_recording().result(timeout=self.timeout)
            demo.frames = s.snapshot().frames
            if not demo.success:
                s.discard().result(timeout=self.timeout)
                return demo
            saved = s.save(labels).result(timeout=self.timeout)
            demo.episode_id, demo.n_demos = saved.episode_id, saved.n_demos
            demo.spans = [{"name": p.name, "instruction": p.instruction, "start": p.start, "end": p.end}
                          for p in relabel(list(spans), labels)]  # what Save applied
        finally:
            s.disengage().result(timeout=self.timeout)
            demo.wall_s = time.perf_counter() - t0
        return demo

    def _drive(self, expert, limit: int) -> tuple[bool, str | None]:
        """Send the expert's targets once per tick until the task succeeds (+ ``settle_ticks``), fails or ``limit``
        ticks have passed. Returns (success, why not)."""
        s = self.session
        last, done_at = -1, None

        def look(seen: int):
            env = s.env
            if env is None or not s.ticking:
                raise TeleopError("teleop stopped ticking")
            if env.step_count == seen:
                return None  # no new tick since the last look: the expert advances once per tick
            p = env.progress
            return env.step_count, ({} if p.done else expert.targets()), p.success, p.failure

        while True:
            out = s.submit(look, last).result(timeout=self.timeout)
            if out is None:
                time.sleep(0.001)
                continue
            last, targets, success, failure = out
            if failure:
                return False, failure
            if success:
                done_at = last if done_at is None else done_at
                if last - done_at >= self.settle_ticks:
                    return True, None
            if last >= limit:
                return bool(success), None if success else f"not done after {limit} ticks"
            for arm, (pos, rot, grip) in targets.items():
                s.set_target(arm, pos, rot)
                s.set_gripper(arm, grip)


__all__ = ["ScriptedOperator", "TeleopDemo"]

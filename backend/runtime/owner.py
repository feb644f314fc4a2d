"""SessionOwner: the sessions that share one simulated robot, and which of them is live.

    owner = SessionOwner(expert=ExpertSession(), teleop=TeleopSession()).start()
    owner.sessions["teleop"].engage("SingleArmGrasp", 0)   # claims the sim: the expert's run stops
    owner.live.name                                       # "teleop": the session the UI shows
    owner.sessions["expert"].run("SingleArmGrasp", 0)     # claims it back: teleop disengages
    owner.stop()

A session claims the sim when it starts driving its env (an expert run, teleop engaging) and releases it when it
stops; on a claim every other session is asked to ``yield_sim()`` (stop its run, disengage), so one session at a time
drives the robot on a small machine. ``live`` is the last claimer until it releases, then the default session (the
first one given). A load/reset alone claims nothing: the UI keeps showing the live session.
"""

from __future__ import annotations

import threading

from backend.runtime.worker import SessionWorker


class SessionOwner:
    """Args:
    sessions: name → session, in order; the first is the default (shown while no other holds the sim).
    """

    def __init__(self, **sessions: SessionWorker):
        if not sessions:
            raise ValueError("a SessionOwner needs at least one session")
        self.sessions: dict[str, SessionWorker] = dict(sessions)
        for s in self.sessions.values():
            if s.owner is not None and s.owner is not self:
                raise ValueError(f"session {s.name!r} already belongs to another owner")
            s.owner = self
        self.default = next(iter(self.sessions.values()))
        self._live = self.default
        self._lock = threading.Lock()

    @property
    def live(self) -> SessionWorker:
        """The session whose env the UI shows."""
        with self._lock:
            return self._live

    def claim(self, session: SessionWorker) -> None:
        """Make ``session`` live; every other session yields the sim."""
        if session not in self.sessions.values():
            raise ValueError(f"session {session.name!r} does not belong to this owner")
        with self._lock:
            self._live = session
        for other in self.sessions.values():
            if other is not session:
                other.yield_sim()

    def release(self, session: SessionWorker) -> None:
        """``session`` stopped driving its env: the default session is live again (if ``session`` was)."""
        with self._lock:
            if self._live is session:
                self._live = self.default

    def start(self) -> "SessionOwner":
        for s in self.sessions.values():
            s.start()
        return self

    def stop(self) -> None:
        for s in self.sessions.values():
            s.stop()


__all__ = ["SessionOwner"]

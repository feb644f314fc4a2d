"""The runtime: sessions that drive a simulated robot on their own worker thread, the owner that keeps one of them
live, and the recording service (rerun ``.rrd`` files and the replay viewer).

    owner = SessionOwner(expert=ExpertSession(), teleop=TeleopSession()).start()
    owner.sessions["expert"].run("SingleArmGrasp", seed=0)      # a Future: the last Snapshot of the run
    owner.live.snapshot()                                        # what the UI shows (images, subtask, poses)
    owner.stop()

Modules: ``worker`` (``SessionWorker``: one thread owns one env; commands in, ``Snapshot``s out, ticking at the
control rate), ``snapshot``, ``episode`` (``EpisodeSession``: reset, then act every tick until the episode ends,
recorded), ``expert`` (``ExpertSession``), ``teleop/`` (``TeleopSession``: operator targets → IK, record, label,
save to the library), ``owner`` (``SessionOwner``), ``recording/`` (``RunRecorder``, readers, ``ReplayViewer``),
``rollout/`` (the closed loop: ``Rollout``, ``run_rollout`` headless, ``PolicyRolloutSession`` on the worker,
``icivla policy eval``), ``errors``.

A new session type plugs in as a small subclass (``rollout.PolicyRolloutSession`` is the full version of the sketch
below, with retrieval, a subtask tracker and 10 Hz → 50 Hz execution). A policy rollout (observe → generate a chunk → execute it one
action per 50 Hz tick) is an ``EpisodeSession`` with its own actor; it inherits the thread, the pacing, the
snapshots, the recording, ``load`` / ``run`` / ``stop_run`` and the owner's claim::

    class PolicySession(EpisodeSession):
        name = kind = "policy"
        source = "policy rollout"

        def __init__(self, policy, **kw):          # policy: infer(obs) -> (k, 14) 50 Hz actions, reset()
            super().__init__(**kw)
            self.policy, self._chunk = policy, []

        def begin(self, env):                       # once per run, after the reset
            self.policy.reset()
            self._chunk = []

        def act(self, obs):                         # every tick, on the worker thread
            if not self._chunk:
                self._chunk = list(self.policy.infer(obs))   # observe → generate a chunk
            return self._chunk.pop(0)                        # execute one action per tick

    owner = SessionOwner(expert=ExpertSession(), teleop=TeleopSession(), policy=PolicySession(my_policy))

A session that does not end by itself (like teleop) subclasses ``SessionWorker`` directly: its commands call
``claim()``, ``build_env``, ``reset_env`` and ``start_ticking()`` on the worker thread and ``tick()`` does one step.
"""

from backend.runtime.episode import EpisodeSession
from backend.runtime.errors import SessionError
from backend.runtime.expert import ExpertSession
from backend.runtime.owner import SessionOwner
from backend.runtime.snapshot import Snapshot
from backend.runtime.teleop import TeleopError, TeleopSession, TeleopSnapshot
from backend.runtime.worker import SessionWorker

__all__ = [
    "EpisodeSession", "ExpertSession", "SessionError", "SessionOwner", "SessionWorker", "Snapshot", "TeleopError",
    "TeleopSession", "TeleopSnapshot",
]

"""ExpertSession: the scripted expert (``sim.experts``) acting in one env on the worker thread, at up to real time.

    session = ExpertSession().start()
    session.load("SingleArmGrasp", seed=0).result(timeout=60)   # reset only
    session.run("SingleArmGrasp", seed=0)                        # reset + run the expert (returns a Future)
    snap = session.snapshot()                                     # latest images, subtask, poses (thread-safe)
    session.stop_run(); session.stop()

Every run is recorded to ``<recordings_dir>/<time>_expert_<task>_seed<seed>.rrd`` (``EpisodeSession``).
"""

from __future__ import annotations

from backend.runtime.episode import EpisodeSession


class ExpertSession(EpisodeSession):
    """``EpisodeSession`` whose actor is the task's scripted expert (its goals recomputed from the live state)."""

    name = kind = "expert"
    source = "scripted expert"
    _expert = None  # the run's ScriptedExpert (worker thread)

    def begin(self, env) -> None:
        from sim.experts import make_expert

        self._expert = make_expert(env)

    def act(self, obs):
        return self._expert.act()


__all__ = ["ExpertSession"]

"""Teleoperation: one env driven by an operator's gripper targets (``sim.teleop``), recorded into the library.

    session = TeleopSession(recordings_dir="data/recordings", data_dir="data").start()
    session.engage("SingleArmGrasp", seed=0).result(timeout=60)   # build/reset the env, start ticking at 50 Hz
    session.set_target("left", pos, rot)                            # any thread (a gizmo's on_update)
    session.set_gripper("left", 0.0)
    session.start_recording().result()                              # resets to the seed, records every tick
    spans = session.stop_recording().result()                       # segmenter's proposed SubtaskSpans
    saved = session.save(["grasp the cube"]).result()               # → library: SaveResult(n_demos=…)
    session.discard(); session.disengage(); session.stop()

A recording keeps, per tick, the observation before the action (images, proprio, gripper positions) and the action,
and writes ``<recordings_dir>/<time>_teleop_<task>_seed<seed>.rrd`` (``backend.runtime.recording.RunRecorder``).
Stop runs the segmenter (``backend.library.segmenter``) over the frames with the task's subtask templates; Save
applies the operator's labels to the proposed spans, builds ``EpisodeData(source="teleop", partition="library")`` and
adds it with its micro-demos to the library in one atomic ``Library.add_episode`` (no retraining) on a separate
thread, so the sim keeps ticking.

Modules: ``session`` (``TeleopSession`` on the runtime's ``SessionWorker``), ``inputs`` (the operator's pending
targets), ``buffer`` (a recording's frames → episode and proposal), ``save`` (labels → library), ``snapshot`` (what
the UI reads), ``errors``.
"""

from backend.runtime.teleop.errors import TeleopError
from backend.runtime.teleop.session import TeleopSession
from backend.runtime.teleop.snapshot import ArmView, SaveResult, TeleopSnapshot

__all__ = ["ArmView", "SaveResult", "TeleopError", "TeleopSession", "TeleopSnapshot"]

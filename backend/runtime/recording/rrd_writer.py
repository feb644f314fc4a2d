"""RunRecorder: one episode (an expert run, later a teleop session or a policy rollout) → one rerun ``.rrd`` file.

    rec = RunRecorder.create(recordings_dir(), kind="expert", task="SingleArmGrasp", seed=0)
    rec.log_episode(env.instruction, [s.instruction for s in env.episode.subtasks])
    rec.log_env_step(obs, env.info(), env.last_action)            # step 0: the state after reset
    obs, info = env.step(action); rec.log_env_step(obs, info, env.last_action)
    rec.log("retrieval/references", rr.TextLog("demo 17"))         # extra entities, at the current step
    path = rec.close(outcome="success")                             # <dir>/<name>.rrd appears only now

The file is written to ``<name>.rrd.tmp`` and renamed on ``close()``: a listing of ``*.rrd`` never shows a half-written
recording, and a crashed process leaves only the ``.tmp`` behind. Timelines: ``step`` (control steps, a sequence) and
``time`` (step / control rate [s]).
"""

from __future__ import annotations

import logging
import os
import re
import time
import uuid
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from backend.library.images import encode_jpeg
from sim.constants import ARM_JOINTS, ARMS, CAMERA_KEYS, CONTROL_HZ

log = logging.getLogger(__name__)

APPLICATION_ID = "icivla"
RRD_SUFFIX = ".rrd"
TMP_SUFFIX = ".tmp"

# Entity paths, spelled once (readers and tests use these too).
CAMERA_ROOT = "cameras"  # cameras/<key>: rr.EncodedImage (JPEG)
JOINT_ROOT = "joints"  # joints/<arm>/position and joints/<arm>/target: rr.Scalars, one series per joint + gripper
GRIPPER_ROOT = "grippers"  # grippers/<arm>/position: rr.Points3D; grippers/<arm>/path: rr.LineStrips3D segments
SUBTASK_INDEX = "subtask/index"  # rr.Scalars, index of the subtask in progress (len(subtasks) once all are done)
SUBTASK_LOG = "subtask/log"  # rr.TextLog, one line whenever the subtask changes
EPISODE = "episode"  # static rr.TextDocument: task, seed, instruction, subtasks
OUTCOME = "episode/outcome"  # rr.TextLog at the last step: success / failure / stopped / error
SERIES_NAMES = [*ARM_JOINTS, "gripper"]  # per arm: 6 joint angles [rad] + gripper opening 0..1
ARM_COLORS = {"left": (230, 110, 40), "right": (40, 120, 230)}
SERIES_COLORS = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75),
                 (60, 60, 60)]  # one per joint; a joint's position and target share it (the target drawn thinner)


def camera_entity(key: str) -> str:
    return f"{CAMERA_ROOT}/{key}"


def joint_entity(arm: str, what: str) -> str:
    """``what``: "position" (measured) or "target" (commanded)."""
    return f"{JOINT_ROOT}/{arm}/{what}"


def gripper_entity(arm: str, what: str) -> str:
    """``what``: "position" (the point at each step) or "path" (one segment per step; the blueprint accumulates)."""
    return f"{GRIPPER_ROOT}/{arm}/{what}"


def recording_name(kind: str, task: str | None = None, seed: int | None = None, when: float | None = None) -> str:
    """E.g. ``20261215-041203_expert_SingleArmGrasp_seed0`` (timestamp first, so names sort by time)."""
    stamp = time.strftime("%Y%m%d-%H%M%S", time.localtime(time.time() if when is None else when))
    parts = [stamp, kind] + ([task] if task else []) + ([f"seed{seed}"] if seed is not None else [])
    return re.sub(r"[^A-Za-z0-9_.-]+", "-", "_".join(parts))


def default_blueprint(cameras=CAMERA_KEYS) -> rrb.Blueprint:
    """Cameras on top; per-arm joint plots and the gripper paths (accumulated up to the cursor) below; subtasks."""
    paths_so_far = [  # on either timeline: everything from the start up to the time cursor
        rrb.VisibleTimeRange(t, start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.cursor_relative())
        for t in ("step", "time")
    ]
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(*[rrb.Spatial2DView(origin=camera_entity(k), name=k) for k in cameras]),
            rrb.Horizontal(
                *[rrb.TimeSeriesView(origin=f"{JOINT_ROOT}/{arm}", name=f"{arm} arm joints") for arm in ARMS],
                rrb.Spatial3DView(origin=GRIPPER_ROOT, name="gripper paths", time_ranges=paths_so_far),
            ),
            rrb.Horizontal(
                rrb.TimeSeriesView(origin="subtask", contents="subtask/index", name="subtask index"),
                rrb.TextLogView(origin="/", contents=[SUBTASK_LOG, OUTCOME], name="subtasks"),
                rrb.TextDocumentView(origin=EPISODE, name="episode"),
            ),
            row_shares=[3, 3, 2],
        ),
        collapse_panels=True,
    )


class RunRecorder:
    """Args:
    path: the final ``.rrd`` path (its directory is created); the data goes to ``<path>.tmp`` until ``close()``.
    jpeg_quality: camera images are stored as JPEG at this quality (None: raw RGB, ~5× larger).
    control_hz: the control rate that maps ``step`` to the ``time`` timeline [Hz].

    Use a recorder from one thread (the one stepping the env).
    """

    def __init__(self, path: str | Path, jpeg_quality: int | None = 75, control_hz: float = CONTROL_HZ):
        self.path = Path(path)
        if self.path.suffix != RRD_SUFFIX:
            raise ValueError(f"recording path must end with {RRD_SUFFIX}: {self.path}")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.tmp_path = self.path.with_name(self.path.name + TMP_SUFFIX)
        self.jpeg_quality = jpeg_quality
        self.control_hz = control_hz
        self.step: int | None = None
        self.n_steps = 0  # log_step calls so far
        self._last_gripper: np.ndarray | None = None
        self._last_subtask: int | None = None
        self._closed = False
        self._rec = rr.RecordingStream(APPLICATION_ID, recording_id=uuid.uuid4())
        self._rec.set_log_tick_enabled(False)
        self._rec.set_log_time_enabled(False)
        self._rec.save(self.tmp_path, default_blueprint=default_blueprint())
        self._rec.send_recording_name(self.path.stem)
        self._rec.log(GRIPPER_ROOT, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        for arm in ARMS:
            for what, width in (("position", 2.0), ("target", 1.0)):
                self._rec.log(joint_entity(arm, what), rr.SeriesLines(
                    names=[f"{n} {what}" for n in SERIES_NAMES], widths=[width] * len(SERIES_NAMES),
                    colors=SERIES_COLORS), static=True)
        self._rec.log(SUBTASK_INDEX, rr.SeriesLines(names=["subtask index"]), static=True)

    @classmethod
    def create(cls, directory: str | Path, kind: str, task: str | None = None, seed: int | None = None,
               **kwargs) -> "RunRecorder":
        """A recorder for a new file in ``directory``, named by time, kind, task and seed (never overwriting)."""
        directory = Path(directory)
        base = recording_name(kind, task, seed)
        path, i = directory / f"{base}{RRD_SUFFIX}", 2
        while path.exists() or path.with_name(path.name + TMP_SUFFIX).exists():
            path, i = directory / f"{base}_{i}{RRD_SUFFIX}", i + 1
        return cls(path, **kwargs)

    # --- logging -----------------------------------------------------------------------------------------------
    def set_step(self, step: int) -> None:
        """Put the ``step`` and ``time`` timelines at ``step`` for everything logged next."""
        self.step = int(step)
        self._rec.set_time("step", sequence=self.step)
        self._rec.set_time("time", duration=self.step / self.control_hz)

    def log(self, entity: str, *archetypes, static: bool = False) -> None:
        """Log any rerun archetype(s) at ``entity`` at the current step (or ``static``): the door for extra entities
        (retrieved references, confidence, plans…). Keep new entities outside the roots used here."""
        self._check_open()
        self._rec.log(entity, *archetypes, static=static)

    def log_episode(self, instruction: str = "", subtasks: list[str] | tuple[str, ...] = (), **fields) -> None:
        """Static description of the episode (markdown): the instruction, the subtasks and any ``fields``."""
        lines = [f"**{k}:** {v}  " for k, v in fields.items()]
        lines += [f"**instruction:** {instruction}", "", *[f"{i + 1}. {s}" for i, s in enumerate(subtasks)]]
        self.log(EPISODE, rr.TextDocument("\n".join(lines), media_type=rr.MediaType.MARKDOWN), static=True)

    def log_step(self, step: int, images: dict[str, np.ndarray] | None = None, proprio: np.ndarray | None = None,
                 target: np.ndarray | None = None, gripper_pos: np.ndarray | None = None,
                 subtask_index: int | None = None, subtask: str | None = None) -> None:
        """Log one control step; any argument left None is skipped.

        Args:
            images: camera key → (H, W, 3) uint8 RGB.
            proprio: (14,) measured state, per arm 6 joint angles [rad] + gripper opening 0..1.
            target: (14,) joint targets in force during the step that ended at ``step`` (``env.last_action``).
            gripper_pos: (2, 3) gripper positions [m] (left, right), robot base frame.
            subtask_index / subtask: the subtask in progress (its instruction is logged when the index changes).
        """
        self._check_open()
        self.set_step(step)
        self.n_steps += 1
        for key, img in (images or {}).items():
            self._rec.log(camera_entity(key), self._image(img))
        n = len(SERIES_NAMES)
        for what, vec in (("position", proprio), ("target", target)):
            if vec is not None:
                vec = np.asarray(vec, dtype=np.float64)
                for i, arm in enumerate(ARMS):
                    self._rec.log(joint_entity(arm, what), rr.Scalars(vec[i * n:(i + 1) * n]))
        if gripper_pos is not None:
            self._log_grippers(np.asarray(gripper_pos, dtype=np.float32))
        if subtask_index is not None:
            self._rec.log(SUBTASK_INDEX, rr.Scalars(float(subtask_index)))
            if subtask_index != self._last_subtask:
                text = f"subtask {subtask_index + 1}: {subtask}" if subtask else f"all subtasks done ({subtask_index})"
                self._rec.log(SUBTASK_LOG, rr.TextLog(text, level=rr.TextLogLevel.INFO))
                self._last_subtask = subtask_index

    def log_env_step(self, obs, info: dict, action: np.ndarray | None = None) -> None:
        """``log_step`` from an ``AlohaEnv`` observation and info dict (``action``: ``env.last_action``)."""
        self.log_step(info["step"], images=obs.images, proprio=obs.proprio, target=action,
                      gripper_pos=obs.gripper_pos, subtask_index=info["subtask_index"],
                      subtask=info.get("subtask_instruction"))

    def _image(self, img: np.ndarray):
        """(H, W, 3) uint8 RGB → JPEG ``rr.EncodedImage`` (or a raw ``rr.Image`` when ``jpeg_quality`` is None)."""
        if not self.jpeg_quality:
            return rr.Image(np.ascontiguousarray(img))
        return rr.EncodedImage(contents=encode_jpeg(img, self.jpeg_quality), media_type="image/jpeg")

    def _log_grippers(self, pos: np.ndarray) -> None:
        for i, arm in enumerate(ARMS):
            color = ARM_COLORS[arm]
            self._rec.log(gripper_entity(arm, "position"), rr.Points3D(pos[i:i + 1], radii=0.004, colors=color))
            if self._last_gripper is not None:  # one segment per step: O(steps) storage; the view accumulates them
                seg = np.stack([self._last_gripper[i], pos[i]])
                self._rec.log(gripper_entity(arm, "path"), rr.LineStrips3D([seg], radii=0.002, colors=color))
        self._last_gripper = pos.copy()

    # --- finishing ---------------------------------------------------------------------------------------------
    def close(self, outcome: str | None = None) -> Path:
        """Log ``outcome`` (e.g. "success", "failed: timeout", "stopped"), finish the file and rename it into place."""
        if self._closed:
            return self.path
        if outcome:
            level = rr.TextLogLevel.INFO if outcome == "success" else rr.TextLogLevel.WARN
            self._rec.log(OUTCOME, rr.TextLog(outcome, level=level))
        self._finish()
        os.replace(self.tmp_path, self.path)
        log.info("recorded %d steps to %s (%.0f kB)", self.n_steps, self.path, self.path.stat().st_size / 1e3)
        return self.path

    def abort(self) -> None:
        """Stop recording and delete the temporary file (nothing appears in the listing)."""
        if not self._closed:
            self._finish()
        self.tmp_path.unlink(missing_ok=True)

    def _finish(self) -> None:
        self._closed = True
        self._rec.flush()
        self._rec.disconnect()  # drops the file sink: writes the footer and closes the file

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError(f"recorder for {self.path.name} is closed")

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> "RunRecorder":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if not self._closed:
            self.close(outcome=f"error: {exc_type.__name__}: {exc}" if exc_type else None)

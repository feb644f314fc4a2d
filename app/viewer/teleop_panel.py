"""The "Teleoperate" GUI folder: drive both grippers with transform gizmos, record a demonstration, label its
subtasks and save it to the library.

Flow: "Start teleop" engages the ``TeleopSession`` with the main panel's task and seed; engaging claims the sim from
the session's owner (an expert run stops; the 3D scene and the camera images then show the teleop env, and "Run
expert" later claims it back); a gizmo at each gripper site sets that arm's target on every client drag
(``on_update``; positions the server sets never fire it); "Open/Close left/right" command the grippers. "Start
recording" resets to the seed and records; "Stop recording" shows the segmenter's proposal as a table with one text
box per subtask (its label, editable); "Save to library" adds the episode and its micro-demos and the library count
below goes up. "Discard" drops the recording. Arrows of a gizmo move along the world axes; its rotation rings turn
the gripper relative to its orientation when the gizmo was placed. A target out of reach is clamped: the arm stops at
the edge of its workspace, a red line joins the gripper to the gizmo and the status line says "IK clamped".
"""

from __future__ import annotations

import html
import logging

import numpy as np
import viser

from backend.runtime import SessionError, TeleopSession, TeleopSnapshot
from sim.constants import ARMS

log = logging.getLogger(__name__)

GIZMO_SCALE = 0.12  # [m] arrow length
GIZMO_ROOT = "/teleop"
CLAMP_COLOR = (230, 40, 40)  # the line from a clamped gripper to its out-of-reach target


def gizmo_name(arm: str) -> str:
    return f"{GIZMO_ROOT}/{arm}_target"


def clamp_line_name(arm: str) -> str:
    return f"{GIZMO_ROOT}/{arm}_clamp"


def label_name(i: int) -> str:
    """The text box holding subtask ``i``'s label (0-based index, 1-based label)."""
    return f"Subtask {i + 1} label"


def _cm(d: float) -> str:
    return f"{d * 100:.1f} cm" if d >= 0.01 else f"{d * 1000:.0f} mm"


def arm_line(arm: str, s: TeleopSnapshot) -> str:
    a = s.arms.get(arm)
    if a is None:
        return f"{arm.capitalize()}: –"
    grip = "open" if a.grip >= 0.5 else "closed"
    track = f"**IK clamped**, {_cm(a.distance)} from target" if a.clamped else f"tracking ({_cm(a.distance)})"
    return f"{arm.capitalize()}: {track} · gripper {grip}"


def teleop_markdown(s: TeleopSnapshot) -> str:
    if s.engaged:
        head = f"**Teleop:** on · {s.ticks_per_s:.0f} ticks/s"
    elif s.status == "loading":
        head = "**Teleop:** loading…"
    else:
        head = "**Teleop:** off"
    if s.recording:
        head += f" · recording {s.frames} frames"
    elif s.pending:
        head += f" · stopped, {s.frames} frames to label"
    lib = "–" if s.library_demos is None else str(s.library_demos)
    lines = [head, arm_line("left", s), arm_line("right", s), f"library: {lib} micro-demos"]
    if s.message:
        lines.append(f"<small>{html.escape(s.message)}</small>")
    return "  \n".join(lines)


def proposal_markdown(s: TeleopSnapshot) -> str:
    """The proposal as a timeline table: subtask i, its name and its frames (first..last)."""
    rows = ["| # | subtask | frames |", "|---|---|---|"]
    rows += [f"| {i + 1} | {sp.name} | {sp.start}..{sp.end - 1} |" for i, sp in enumerate(s.proposal)]
    return f"**Proposed subtasks** ({s.frames} frames)\n\n" + "\n".join(rows)


def _set(handle, attr: str, value) -> None:
    """Set a GUI property only when it changes (every assignment is a message to each client)."""
    if getattr(handle, attr) != value:
        setattr(handle, attr, value)


class TeleopPanel:
    """Args:
    server: the viser server.
    session: the teleop runtime (the panel never steps MuJoCo itself).
    main: the main ``ControlPanel``: its ``selection()`` picks what teleop loads; a new task re-engages teleop.
    """

    def __init__(self, server: viser.ViserServer, session: TeleopSession, main=None):
        self.server, self.session, self.main = server, session, main
        gui = server.gui
        self.folder = gui.add_folder("Teleoperate")
        with self.folder:
            self.engage_button = gui.add_button("Start teleop", icon=viser.Icon.HAND_GRAB)
            self.end_button = gui.add_button("End teleop", visible=False)
            self.grip_buttons = {}
            for arm in ARMS:
                for opening, verb in ((1.0, "Open"), (0.0, "Close")):
                    b = gui.add_button(f"{verb} {arm}", visible=False)
                    b.on_click(lambda _, arm=arm, opening=opening: self._grip(arm, opening))
                    self.grip_buttons[(arm, verb)] = b
            self.record_button = gui.add_button("Start recording", color="red", icon=viser.Icon.PLAYER_RECORD,
                                                visible=False)
            self.stop_button = gui.add_button("Stop recording", icon=viser.Icon.PLAYER_STOP, visible=False)
            self.discard_button = gui.add_button("Discard", icon=viser.Icon.TRASH, visible=False)
            self.status = gui.add_markdown(teleop_markdown(TeleopSnapshot()))
        self.proposal_folder = None
        self.label_boxes: list = []
        self.save_button = None
        self.gizmos: dict[str, viser.TransformControlsHandle] = {}
        self.clamp_lines: dict[str, viser.LineSegmentsHandle] = {}
        self._base_rot: dict[str, np.ndarray] = {}  # arm → gripper rotation when its gizmo was placed
        self._episode_id = -1
        self._proposal_id = 0
        self._shown = ""

        self.engage_button.on_click(lambda _: self._engage())
        self.end_button.on_click(lambda _: self._call(self.session.disengage))
        self.record_button.on_click(lambda _: self._call(self.session.start_recording, True, self._task_seed()[1]))
        self.stop_button.on_click(lambda _: self._call(self.session.stop_recording))
        self.discard_button.on_click(lambda _: self._call(self.session.discard))
        if main is not None:
            main.task.on_update(lambda _: self._reengage())

    # --- actions -----------------------------------------------------------------------------------------------
    def _task_seed(self) -> tuple[str, int]:
        if self.main is not None:
            return self.main.selection()
        s = self.session.snapshot()
        return s.task, s.seed or 0

    def _engage(self) -> None:
        task, seed = self._task_seed()
        if task:
            self._call(self.session.engage, task, seed)

    def _reengage(self) -> None:
        if self.session.snapshot().engaged:
            self._engage()

    def _grip(self, arm: str, opening: float) -> None:
        try:
            self.session.set_gripper(arm, opening)
        except ValueError:
            log.exception("teleop: bad gripper command")

    def _call(self, fn, *args) -> None:
        """Send a command; refusals and errors show up in the status line (the session publishes them)."""
        try:
            fn(*args)
        except RuntimeError as e:  # a SessionError (refused now), or the session is not started
            log.warning("teleop: %s", e)

    def _save(self) -> None:
        labels = [box.value for box in self.label_boxes]
        try:
            self.session.save(labels)
        except SessionError as e:
            log.warning("teleop: %s", e)

    # --- gizmos ------------------------------------------------------------------------------------------------
    def _place_gizmos(self, s: TeleopSnapshot) -> None:
        """A gizmo at each gripper site, axes along the world's (created once, moved at every reset)."""
        for arm in ARMS:
            a = s.arms[arm]
            self._base_rot[arm] = a.gripper_rot.copy()
            if arm not in self.gizmos:
                g = self.server.scene.add_transform_controls(
                    gizmo_name(arm), scale=GIZMO_SCALE, depth_test=False, line_width=3.0,
                    position=tuple(a.gripper_pos), wxyz=(1.0, 0.0, 0.0, 0.0),
                )
                g.on_update(lambda event, arm=arm: self._on_gizmo(arm, event.target))
                self.gizmos[arm] = g
            else:
                self.gizmos[arm].position = tuple(a.gripper_pos)
                self.gizmos[arm].wxyz = (1.0, 0.0, 0.0, 0.0)
                self.gizmos[arm].visible = True

    def _on_gizmo(self, arm: str, handle) -> None:
        import mink  # here, not at the top: mink imports mujoco, which must come after sim sets MUJOCO_GL

        rot = mink.SO3(np.asarray(handle.wxyz, float)).normalize().as_matrix() @ self._base_rot[arm]
        try:
            self.session.set_target(arm, np.asarray(handle.position, float), rot)
        except ValueError:
            log.exception("teleop: bad gizmo pose")

    def _hide_gizmos(self) -> None:
        for g in self.gizmos.values():
            _set(g, "visible", False)

    def _show_clamps(self, s: TeleopSnapshot) -> None:
        """A red line from each clamped gripper to its out-of-reach target; hidden while the arm tracks."""
        for arm in ARMS:
            a = s.arms.get(arm) if s.engaged else None
            line = self.clamp_lines.get(arm)
            if a is not None and a.clamped:
                pts = np.stack([a.gripper_pos, a.target_pos])[None].astype(np.float32)  # (1, 2, 3)
                if line is None:
                    self.clamp_lines[arm] = self.server.scene.add_line_segments(
                        clamp_line_name(arm), pts, CLAMP_COLOR, thickness=3.0, thickness_units="screen")
                else:
                    line.points = pts
                    _set(line, "visible", True)
            elif line is not None:
                _set(line, "visible", False)

    # --- proposal ----------------------------------------------------------------------------------------------
    def _show_proposal(self, s: TeleopSnapshot) -> None:
        self._clear_proposal()
        gui = self.server.gui
        with self.folder:
            self.proposal_folder = gui.add_folder("Label subtasks")
        with self.proposal_folder:
            gui.add_markdown(proposal_markdown(s))
            self.label_boxes = [gui.add_text(label_name(i), sp.instruction) for i, sp in enumerate(s.proposal)]
            self.save_button = gui.add_button("Save to library", color="green", icon=viser.Icon.DEVICE_FLOPPY)
            self.save_button.on_click(lambda _: self._save())

    def _clear_proposal(self) -> None:
        if self.proposal_folder is not None:
            self.proposal_folder.remove()
        self.proposal_folder, self.label_boxes, self.save_button = None, [], None

    # --- refresh -----------------------------------------------------------------------------------------------
    def refresh(self, s: TeleopSnapshot | None = None) -> None:
        """Bring the folder up to the session's latest snapshot (the viewer calls this a few times a second)."""
        s = s or self.session.snapshot()
        if s.engaged and s.arms and s.episode_id != self._episode_id:
            self._place_gizmos(s)
            self._episode_id = s.episode_id
        elif not s.engaged and self.gizmos:
            self._hide_gizmos()
            self._episode_id = -1
        self._show_clamps(s)
        if s.proposal and s.proposal_id != self._proposal_id:
            self._show_proposal(s)
            self._proposal_id = s.proposal_id
        elif not s.proposal and self.proposal_folder is not None:
            self._clear_proposal()
        if self.save_button is not None:
            _set(self.save_button, "disabled", s.saving)
        on = s.engaged
        _set(self.engage_button, "visible", not on)
        _set(self.end_button, "visible", on)
        for b in self.grip_buttons.values():
            _set(b, "visible", on)
        _set(self.record_button, "visible", on and not s.recording and not s.pending)
        _set(self.stop_button, "visible", s.recording)
        _set(self.discard_button, "visible", s.recording or s.pending)
        text = teleop_markdown(s)
        if text != self._shown:
            self.status.content = text
            self._shown = text

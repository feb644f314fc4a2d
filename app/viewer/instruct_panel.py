"""The "Instruct" GUI folder: type an instruction, press Run, and watch the policy do it.

Type free text ("pick up the cube and lift it"), optionally a scene and a seed (empty: the first evaluation seed whose
scene fits the plan), N_e and the policy; **Run** plans it and starts the rollout (text that maps to no known task or
library episode shows the planner's message and nothing runs). The rollout plays in the 3D scene and the camera
views (the policy session is live); the folder shows the plan with the current subtask, the chunk confidence, the
**references strip** (the N_e demos of the latest chunk: library thumbnails, subtask, score) which changes when the
references do, the timeline of switches (start / subtask changed / low-confidence refresh) and, once the run has
ended, **Open in rerun** for its log. **Stop** stops the run; **Reset** stops it and reloads the scene.

The panel is a client of the workbench's ``RunManager``, like the runs API: it follows the newest run, whoever
started it, so every browser (and an API client) sees the same run.
"""

from __future__ import annotations

import html
import logging
import threading

import viser

from app.viewer.instruct_view import (
    plan_markdown, references_markdown, references_strip, status_markdown, timeline_markdown,
)
from app.viewer.recordings_panel import replay_markdown
from backend.library import LibraryError
from backend.library.partitions import SEED_MAX
from sim.constants import CAMERA_KEYS

log = logging.getLogger(__name__)

FROM_PLAN = "(from the plan)"
REFERENCES_LABEL = "References strip"
INSTRUCTION_LABEL = "Instruction (free text)"
DEFAULT_INSTRUCTION = "pick up the cube and lift it"


class InstructPanel:
    """Args:
    server: the viser server.
    runs: the workbench's ``backend.runtime.runs.RunManager``.
    tasks: the scene choices.
    library: a ``Library`` or a callable returning one (the reference thumbnails).
    replay: the rerun ``ReplayViewer`` ("Open in rerun"; None: no button).
    """

    def __init__(self, server: viser.ViserServer, runs, tasks: list[str], library=None, replay=None):
        self.server, self.runs, self.replay = server, runs, replay
        self._library = library
        self._lock = threading.RLock()
        self.shown_id: str | None = None
        self.shown_refs: tuple[str, ...] | None = None
        self.ref_changes = 0  # how often the strip was redrawn with other references (for tests and the UI)
        self._shown: dict[str, str] = {}
        self._policies: tuple = ()
        gui = server.gui
        self.folder = gui.add_folder("Instruct", order=-1)
        with self.folder:
            self.policy_md = gui.add_markdown("")
            self.instruction = gui.add_text(INSTRUCTION_LABEL, DEFAULT_INSTRUCTION)
            self.scene = gui.add_dropdown("Scene", (FROM_PLAN, *tasks), initial_value=FROM_PLAN)
            self.seed = gui.add_text("Seed (empty: auto)", "")
            self.n_context = gui.add_slider("N_e", min=0, max=5, step=1, initial_value=3)
            self.policy = gui.add_dropdown("Policy", ("(default)",), visible=False)
            self.run_button = gui.add_button("Run", color="green", icon=viser.Icon.PLAYER_PLAY)
            self.stop_button = gui.add_button("Stop run", color="red", icon=viser.Icon.PLAYER_STOP)
            self.reset_button = gui.add_button("Reset", icon=viser.Icon.REFRESH)
            self.message = gui.add_markdown("")
            self.status = gui.add_markdown("")
            self.plan = gui.add_markdown("")
            self.refs_md = gui.add_markdown("")
            self.strip = gui.add_image(references_strip([]), label=REFERENCES_LABEL, format="jpeg", visible=False)
            self.timeline = gui.add_markdown("")
            self.rerun_button = gui.add_button("Open in rerun", icon=viser.Icon.PLAYER_PLAY, visible=False)
            self.rerun_md = gui.add_markdown("")
        self.run_button.on_click(lambda _: self.run())
        self.stop_button.on_click(lambda _: self.stop())
        self.reset_button.on_click(lambda _: self.reset())
        self.rerun_button.on_click(lambda _: self.open_rerun())

    # --- actions -----------------------------------------------------------------------------------------------
    def _seed(self) -> int | None:
        text = self.seed.value.strip()
        if not text:
            return None
        if not text.isdigit() or int(text) > SEED_MAX:
            raise ValueError(f"the seed must be empty (auto) or an integer in 0..{SEED_MAX}, got {text!r}")
        return int(text)

    def run(self):
        """Plan the instruction and start the run; the planner's refusal (or a bad field) is shown, nothing runs."""
        with self._lock:
            self._say("Planning…")
            try:
                policy = None if self.policy.value == "(default)" else self.policy.value
                task = None if self.scene.value == FROM_PLAN else self.scene.value
                state = self.runs.start(self.instruction.value, task=task, seed=self._seed(),
                                        n_context=int(self.n_context.value), policy=policy)
            except ValueError as e:  # the planner's UnknownInstructionError, a bad seed, a scene against the plan
                self._say(f"**Nothing runs:** {html.escape(str(e))}", error=True)
                return None
            except RuntimeError as e:  # no policy (still loading, no library)
                self._say(f"**Cannot run:** {html.escape(str(e))}", error=True)
                return None
            self._say("")
            self.refresh(state)
            return state

    def stop(self) -> None:
        s = self.runs.latest()
        if s is not None and s.active:
            self.runs.stop(s.id, timeout=2.0)

    def reset(self) -> None:
        """Stop the run and reload its scene at its seed (the robot back at the start)."""
        s = self.runs.latest()
        if s is not None:
            if s.active:
                self.runs.stop(s.id, timeout=5.0)
            if s.seed is not None:
                self.runs.session.load(s.task, s.seed)
        self._say("<small>Reset: the scene is back at its start.</small>")

    def open_rerun(self) -> str | None:
        s = self.runs.latest()
        path = None if s is None else self.runs.recording(s.id)
        if path is None or self.replay is None:
            return None
        try:
            url = self.replay.start(path)
        except Exception as e:  # the rerun binary missing, a port clash: say so, keep the panel
            self.rerun_md.content = f"<small>rerun failed: {html.escape(str(e))}</small>"
            return None
        self.rerun_md.content = replay_markdown(path.name, url)
        return url

    def _say(self, text: str, error: bool = False) -> None:
        self.message.content = (f'<span style="color:#b00020">{text}</span>' if error and text else text)

    # --- refresh -----------------------------------------------------------------------------------------------
    def _set(self, key: str, handle, text: str) -> None:
        if self._shown.get(key) != text:
            handle.content = text
            self._shown[key] = text

    def _show_policies(self) -> None:
        st = self.runs.status()
        names = tuple(p["name"] for p in st["policies"])
        if names != self._policies and names:
            self._policies = names
            self.policy.options = ("(default)", *names)
            self.policy.visible = len(names) > 1
        line = (f"**Policy:** {html.escape(st['policies'][0]['name'])} — {html.escape(st['policies'][0]['description'])}"
                if st["ready"] else f"**Policy:** {html.escape(st['message'])}")
        if st["ready"] and not st["policies"][0]["learned"]:
            line += "  \n<small>no trained checkpoint given (`icivla serve --policy DIR`): it replays the library</small>"
        self._set("policy", self.policy_md, line)

    def refresh(self, state=None) -> None:
        """Bring the folder up to the newest run (the viewer calls this a few times a second)."""
        with self._lock:
            self._show_policies()
            s = state or self.runs.latest()
            if s is None:
                return
            if s.id != self.shown_id:
                self.shown_id, self.shown_refs = s.id, None
                self.rerun_md.content = ""
            self._set("status", self.status, status_markdown(s, self.runs.config.confidence_threshold))
            self._set("plan", self.plan, plan_markdown(s))
            self._set("refs", self.refs_md, references_markdown(s))
            self._set("timeline", self.timeline, timeline_markdown(s))
            ids = tuple(r.demo_id for r in s.references)
            if ids != self.shown_refs:
                if ids:
                    self.strip.image = references_strip([[self._thumb(d, c) for c in CAMERA_KEYS] for d in ids])
                    self.ref_changes += self.shown_refs is not None
                self.strip.visible = bool(ids)
                self.shown_refs = ids
            ready = self.runs.recording(s.id) is not None and self.replay is not None
            if self.rerun_button.visible != ready:
                self.rerun_button.visible = ready

    def _thumb(self, demo_id: str, camera: str) -> bytes | None:
        try:
            lib = self._library() if callable(self._library) else self._library
            return None if lib is None else lib.image(demo_id, camera)
        except (LibraryError, OSError):
            return None


__all__ = ["FROM_PLAN", "INSTRUCTION_LABEL", "InstructPanel", "REFERENCES_LABEL"]

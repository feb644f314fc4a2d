"""Viewer: a viser server showing the live session of a ``SessionOwner`` — 3D scene, controls, camera images —
refreshed by a thread. Which session is live is the owner's answer (``owner.live``), never the viewer's."""

from __future__ import annotations

import logging
import threading

import viser

from app.viewer.instruct_panel import InstructPanel
from app.viewer.library_panel import LibraryPanel
from app.viewer.panel import ControlPanel
from app.viewer.recordings_panel import RecordingsPanel
from app.viewer.retrieval_panel import RetrievalPanel
from app.viewer.scene import MjSceneView
from app.viewer.teleop_panel import TeleopPanel
from app.viewer.ws_guard import guarded_viser
from backend.api.trust import TrustPolicy
from backend.runtime import SessionOwner

log = logging.getLogger(__name__)


class Viewer:
    """Args:
    owner: the sessions to show and drive (the viewer never steps MuJoCo itself): ``owner.sessions["expert"]``
        (an ``ExpertSession``) backs the main panel; a ``"teleop"`` session adds the "Teleoperate" folder. The scene
        and the camera images show ``owner.live``.
    tasks / task / seed: the task choices and the initial selection.
    host / port: where viser serves (port 0: a free port).
    pose_hz / panel_hz: how often body poses and the panel (status text, camera images) are refreshed.
    replay: a ``backend.runtime.recording.ReplayViewer``: adds the "Recordings" folder for the expert's
        ``recordings_dir``.
    library: a ``backend.library.Library`` (or a callable returning one): adds the "Library" folder, which
        reloads within ~2 s of any commit to it (a teleop Save, an API edit).
    retrieval: a ``backend.runtime.retrieval.RetrievalService``: adds the "Retrieval" folder (top-K references of a
        library or validation item, the embedding map), redrawn within ~2 s of any commit to the library.
    runs: a ``backend.runtime.runs.RunManager``: adds the "Instruct" folder (type an instruction, Run, watch the
        rollout, its plan, references and timeline); its runs' session is one of ``owner``'s.
    trust: who may open the page and its websocket (``app/viewer/ws_guard.py``; None: ``TrustPolicy()``, loopback
        Host names and same-origin websockets only).
    """

    def __init__(self, owner: SessionOwner, tasks: list[str], task: str, seed: int = 0,
                 host: str = "127.0.0.1", port: int = 0, pose_hz: float = 20.0, panel_hz: float = 5.0,
                 replay=None, library=None, trust: TrustPolicy | None = None, retrieval=None, runs=None):
        self.owner = owner
        self.session = session = owner.sessions["expert"]
        teleop = owner.sessions.get("teleop")
        with guarded_viser(trust or TrustPolicy()):
            self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self.server.gui.configure_theme(control_width="large", show_share_button=False, dark_mode=False)
        # The default HDRI environment map stalls software-WebGL browsers; light the scene with plain lights.
        self.server.scene.configure_environment_map(hdri=None)
        self.server.scene.configure_default_lights(enabled=True, cast_shadow=False)
        self.server.scene.add_light_hemisphere("/lights/sky", sky_color=(255, 255, 255), ground_color=(90, 90, 100),
                                               intensity=1.2)
        self.server.scene.set_up_direction("+z")
        cam = self.server.initial_camera
        cam.position, cam.look_at, cam.up = (0.0, -1.05, 0.75), (0.0, 0.0, 0.1), (0.0, 0.0, 1.0)
        self.panel = ControlPanel(self.server, session, tasks, task, seed)
        self.teleop = teleop
        self.teleop_panel = TeleopPanel(self.server, teleop, self.panel) if teleop is not None else None
        self.recordings = RecordingsPanel(self.server, session.recordings_dir, replay) if replay is not None else None
        self.library_panel = LibraryPanel(self.server, library) if library is not None else None
        self.retrieval_panel = (RetrievalPanel(self.server, retrieval, session.recordings_dir, replay)
                                if retrieval is not None else None)
        self.instruct = (InstructPanel(self.server, runs, tasks, library, replay) if runs is not None else None)
        self.scene: MjSceneView | None = None
        self._model_id = self._episode_id = self._frame = -1
        self._pose_period = 1.0 / pose_hz
        self._panel_every = max(1, round(pose_hz / panel_hz))
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="viewer-refresh", daemon=True)

    @property
    def port(self) -> int:
        return self.server.get_port()

    @property
    def url(self) -> str:
        return f"http://{self.server.get_host()}:{self.port}/"

    def start(self) -> "Viewer":
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(5.0)
        self.server.stop()

    def _loop(self) -> None:
        tick = 0
        while not self._stop.wait(self._pose_period):
            try:
                self.refresh(panel=tick % self._panel_every == 0)
            except Exception:  # keep the UI alive; the next tick retries
                log.exception("viewer refresh failed")
            tick += 1

    def refresh(self, panel: bool = True) -> None:
        """Bring the scene (and, with ``panel``, the GUI) up to the live session's latest snapshot."""
        s = self.owner.live.snapshot()
        if s.model is not None and s.model_id != self._model_id:  # model ids are unique across sessions
            if self.scene is not None:
                self.scene.remove()
            self.scene = MjSceneView(self.server, s.model)
            self._model_id, self._episode_id, self._frame = s.model_id, -1, -1
        if self.scene is not None and s.model_id == self._model_id:
            if s.episode_id != self._episode_id and s.geom_rgba is not None:
                self.scene.set_colors(s.geom_rgba)
                self._episode_id = s.episode_id
            if s.frame != self._frame and s.body_pos is not None:
                self.scene.set_poses(s.body_pos, s.body_quat)
                self._frame = s.frame
        if panel:
            self.panel.refresh(s)
            if self.teleop_panel is not None:
                self.teleop_panel.refresh()
            if self.recordings is not None:
                self.recordings.refresh()
            if self.library_panel is not None:
                self.library_panel.refresh()
            if self.retrieval_panel is not None:
                self.retrieval_panel.refresh()
            if self.instruct is not None:
                self.instruct.refresh()

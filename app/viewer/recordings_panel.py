"""The "Recordings" GUI folder: the ``.rrd`` files (newest first) and "Replay in rerun", which links the viewer."""

from __future__ import annotations

import html
import logging
import time
from pathlib import Path

import viser

from backend.runtime.recording import ReplayViewer, find_recording, list_recordings

log = logging.getLogger(__name__)

NO_RECORDINGS = "(no recordings yet)"


def replay_markdown(name: str, url: str) -> str:
    """A link to the viewer (opens a new tab) and the URL itself, to copy."""
    href = html.escape(url, quote=True)
    return (f'Replaying **{html.escape(name)}**: <a href="{href}" target="_blank" rel="noopener">open the rerun '
            f'viewer</a>  \n<small>{html.escape(url)}</small>')


class RecordingsPanel:
    """Args:
    server: the viser server to add the folder to.
    directory: where the recordings are (rescanned every ``rescan_s`` seconds by ``refresh``).
    replay: the one rerun viewer (starting a replay stops the previous one).
    """

    def __init__(self, server: viser.ViserServer, directory: str | Path, replay: ReplayViewer,
                 rescan_s: float = 1.0):
        self.directory = Path(directory)
        self.replay = replay
        self.rescan_s = rescan_s
        self._scanned_at = -float("inf")
        gui = server.gui
        with gui.add_folder("Recordings"):
            names = self._names()
            self.recordings = gui.add_dropdown("Recording", names, initial_value=names[0])
            self.replay_button = gui.add_button("Replay in rerun", icon=viser.Icon.PLAYER_PLAY)
            self.stop_button = gui.add_button("Close replay", icon=viser.Icon.X)
            self.link = gui.add_markdown("<small>Pick a recording and replay it in the rerun web viewer.</small>")
        self.replay_button.on_click(lambda _: self.start_replay())
        self.stop_button.on_click(lambda _: self.stop_replay())

    def _names(self) -> list[str]:
        return [r.name for r in list_recordings(self.directory)] or [NO_RECORDINGS]

    def refresh(self, force: bool = False) -> None:
        """Rescan the directory (at most every ``rescan_s`` unless ``force``); a new newest file gets selected
        when the newest one was selected."""
        now = time.monotonic()
        if not force and now - self._scanned_at < self.rescan_s:
            return
        self._scanned_at = now
        names = self._names()
        old = self.recordings.options
        if tuple(names) == tuple(old):
            return
        follow_newest = self.recordings.value == old[0]
        self.recordings.options = names
        if follow_newest:
            self.recordings.value = names[0]

    def start_replay(self) -> str | None:
        """Serve the selected recording in the rerun viewer and show its link; returns the URL (None on failure)."""
        name = self.recordings.value
        if name == NO_RECORDINGS:
            self.link.content = "No recording to replay yet: run the expert first."
            return None
        self.link.content = f"Starting the rerun viewer for **{html.escape(name)}**…"
        try:
            url = self.replay.start(find_recording(self.directory, name))
        except Exception as e:  # shown in the panel; the UI keeps running
            log.exception("replay of %s failed", name)
            self.link.content = f"Replay failed: {html.escape(f'{type(e).__name__}: {e}')}"
            return None
        self.link.content = replay_markdown(name, url)
        return url

    def stop_replay(self) -> None:
        self.replay.stop()
        self.link.content = "<small>Replay stopped.</small>"

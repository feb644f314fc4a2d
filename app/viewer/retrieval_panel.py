"""The "Retrieval" GUI folder: audit what the retriever retrieves.

Pick a query — type a micro-demo id ("Query demo id" + "Search") or "Random" from the library or validation
partition, or a **live query**: any frame of a validation episode ("Live episode" + "Step" + "Query this frame"),
embedded from what the robot would observe then (instructions, that frame's cameras and proprio) — and see its
top-K library references: a strip of the overhead + wrist thumbnails, the global and subtask instruction, the phase,
the cosine score and the DTW cost (marked offline: it uses the query's recorded future). "Show #i" opens that
reference's source episode below (its subtask spans and a contact sheet of its micro-demos, the Library panel's
views) and "Open in rerun" replays it: its live recording when the recordings dir holds one, else a recording
written from the episode's stored frames on first use (cached, ``backend/runtime/recording/episode_rrd.py``) with
the retrieved micro-demo's frames marked. The **embedding map** is the
library's vectors in 2D (PCA), coloured by task / subtask / phase, with the query (star) and its top-K (rings).

The panel talks to a ``backend.runtime.retrieval.RetrievalService``. ``refresh()`` (called by the viewer a few times
a second) checks the library's committed version every ``poll_s`` and redraws the map (and re-runs the query) when
it moved. Without a retriever the folder says so ("no retriever loaded: run `icivla retriever train` …").
"""

from __future__ import annotations

import html
import logging
import random
import threading
import time
from pathlib import Path

import numpy as np
import viser

from app.viewer.library_view import contact_sheet, episode_markdown, pick_demos
from app.viewer.recordings_panel import replay_markdown
from app.viewer.retrieval_view import COLOR_BY, camera_strip, map_image, query_markdown, reference_markdown
from backend.library import LibraryError
from backend.runtime.recording.episode_rrd import episode_recording
from sim.constants import CAMERA_KEYS

log = logging.getLogger(__name__)

QUERY_PARTITIONS = ("library", "validation")
LIVE_PARTITION = "validation"
NO_EPISODES = "(no validation episodes)"
MAX_K = 10
N_THUMBS = 8


def reference_image_label(rank: int) -> str:
    return f"Reference {rank}"


class RetrievalPanel:
    """Args:
    server: the viser server.
    service: a ``RetrievalService`` (the retriever, or none, and the shared library).
    recordings_dir / replay: where recordings are and the rerun ``ReplayViewer`` ("Open in rerun"); None: no button.
    poll_s: [s] how often ``refresh`` checks the library's version.
    k: references shown at first (1..``MAX_K``).
    """

    def __init__(self, server: viser.ViserServer, service, recordings_dir: str | Path | None = None, replay=None,
                 poll_s: float = 2.0, k: int = 3, seed: int = 0):
        self.server, self.service, self.poll_s = server, service, poll_s
        self.recordings_dir = None if recordings_dir is None else Path(recordings_dir)
        self.replay = replay
        self._rng = random.Random(seed)
        self._lock = threading.RLock()
        self._polled_at, self._seq = -float("inf"), None
        self.result: dict | None = None  # the last query's answer
        self.shown_episode: str | None = None
        self._ref_handles: list = []
        gui = server.gui
        self.folder = gui.add_folder("Retrieval")
        with self.folder:
            self.status = gui.add_markdown("")
            self.demo_id = gui.add_text("Query demo id", "")
            self.partition = gui.add_dropdown("Random from", QUERY_PARTITIONS)
            self.actions = gui.add_button_group("Query", ("Search", "Random"))
            self.k = gui.add_slider("K", min=1, max=MAX_K, step=1, initial_value=k)
            self.live_folder = gui.add_folder("Live query")
            self.query_md = gui.add_markdown("")
            self.refs_folder = gui.add_folder("References")
            self.episode_folder = gui.add_folder("Reference episode", expand_by_default=True)
            self.color_by = gui.add_dropdown("Map colour", COLOR_BY)
            self.map = gui.add_image(np.full((8, 8, 3), 255, np.uint8), label="Embedding map", format="png",
                                     visible=False)  # drawn on the first refresh (matplotlib loads only then)
            self.message = gui.add_markdown("")
        with self.live_folder:
            self.live_episode = gui.add_dropdown("Live episode", (NO_EPISODES,))
            self.live_step = gui.add_slider("Step", min=0, max=1, step=1, initial_value=0)
            self.live_button = gui.add_button("Query this frame", icon=viser.Icon.SEARCH)
        with self.episode_folder:
            self.episode_md = gui.add_markdown("")
            self.episode_sheet = gui.add_image(contact_sheet([], []), label="Episode micro-demos", format="jpeg",
                                               visible=False)
            self.rerun_button = gui.add_button("Open in rerun", icon=viser.Icon.PLAYER_PLAY, visible=False)
            self.rerun_md = gui.add_markdown("")
        self.actions.on_click(lambda e: self.random_query() if e.target.value == "Random" else self.search())
        self.k.on_update(lambda _: (self.live_search() if self.result["query"].get("live") else self.search())
                         if self.result is not None else None)
        self.color_by.on_update(lambda _: self.draw_map())
        self.rerun_button.on_click(lambda _: self.open_rerun())
        self.live_episode.on_update(lambda _: self._live_episode_changed())
        self.live_button.on_click(lambda _: self.live_search())
        self.shown_reference: dict | None = None
        self._live_lengths: dict[str, int] = {}

    # --- polling -----------------------------------------------------------------------------------------------
    def refresh(self, force: bool = False) -> None:
        """Redraw when the library's committed version moved (checked at most every ``poll_s`` unless ``force``)."""
        now = time.monotonic()
        if not force and now - self._polled_at < self.poll_s:
            return
        self._polled_at = now
        with self._lock:
            try:
                seq = self.service.library().snapshot().seq
                if force or seq != self._seq:
                    self._seq = seq
                    self.status.content = f"<small>{html.escape(self.service.status())}</small>"
                    self._refresh_live_episodes()
                    if self.result is not None and self.result["query"].get("live"):
                        self.draw_map()
                    elif self.result is not None:
                        self.search()
                    else:
                        self.draw_map()
            except Exception as e:  # shown in the panel; the next poll retries
                log.exception("retrieval panel: refresh failed")
                self._say(f"retrieval unavailable: {type(e).__name__}: {e}")

    # --- queries -----------------------------------------------------------------------------------------------
    def random_query(self) -> dict | None:
        with self._lock:
            rows, total = self.service.library().list_demos(partition=self.partition.value, limit=1 << 31)
            if not total:
                self._say(f"No {self.partition.value} micro-demos in the library.")
                return None
            self.demo_id.value = self._rng.choice(rows)["demo_id"]
            return self.search()

    def search(self) -> dict | None:
        """Run the query in "Query demo id" with the slider's K; show its references and redraw the map."""
        with self._lock:
            demo_id = self.demo_id.value.strip()
            if not demo_id:
                self._say("Type a micro-demo id, or press Random.")
                return None
            try:
                res = self.service.query(demo_id, int(self.k.value))
            except (LibraryError, RuntimeError, ValueError) as e:  # unknown id, no retriever, no vectors
                self._say(str(e))
                self.result = None
                self._show_references([])
                self.draw_map()
                return None
            return self._show_result(res)

    # --- live queries ------------------------------------------------------------------------------------------
    def _refresh_live_episodes(self) -> None:
        rows, _ = self.service.library().list_episodes(partition=LIVE_PARTITION, limit=1 << 31)
        self._live_lengths = {r["episode_id"]: int(r["length"]) for r in rows}
        names = tuple(self._live_lengths) or (NO_EPISODES,)
        if tuple(self.live_episode.options) != names:
            keep = self.live_episode.value if self.live_episode.value in names else names[0]
            self.live_episode.options = names
            self.live_episode.value = keep
        self._live_episode_changed()

    def _live_episode_changed(self) -> None:
        n = self._live_lengths.get(self.live_episode.value, 1)
        if self.live_step.max != max(n - 1, 1):
            self.live_step.max = max(n - 1, 1)
            self.live_step.value = min(int(self.live_step.value), n - 1)

    def live_search(self) -> dict | None:
        """Query with frame "Step" of "Live episode" as the robot would observe it; show references and the map."""
        with self._lock:
            episode = self.live_episode.value
            if episode == NO_EPISODES:
                self._say("No validation episode in the library to query from.")
                return None
            try:
                res = self.service.live_query(episode, int(self.live_step.value), int(self.k.value))
            except (LibraryError, RuntimeError, ValueError) as e:  # no frames kept, no retriever, no vectors
                self._say(str(e))
                return None
            return self._show_result(res)

    def _show_result(self, res: dict) -> dict:
        """A query's answer on the panel: the query, its references and the map."""
        self.result = res
        self.query_md.content = query_markdown(res["query"])
        self._show_references(res["references"])
        self._say("")
        self.draw_map()
        return res

    def _show_references(self, refs: list[dict]) -> None:
        for h in self._ref_handles:
            h.remove()
        self._ref_handles = []
        if not refs:
            self.query_md.content = ""
        gui, lib = self.server.gui, self.service.library()
        with self.refs_folder:
            for i, r in enumerate(refs, 1):
                md = gui.add_markdown(reference_markdown(i, r))
                img = gui.add_image(camera_strip([self._thumb(lib, r["demo_id"], c) for c in CAMERA_KEYS]),
                                    label=reference_image_label(i), format="jpeg")
                button = gui.add_button(f"Show #{i}", icon=viser.Icon.EYE)
                button.on_click(lambda _, ref=r: self.show_episode(ref["episode_id"], ref))
                self._ref_handles += [md, img, button]

    @staticmethod
    def _thumb(lib, demo_id: str, camera: str) -> bytes | None:
        try:
            return lib.image(demo_id, camera)
        except LibraryError:
            return None

    # --- a reference's source episode ----------------------------------------------------------------------------
    def show_episode(self, episode_id: str, reference: dict | None = None) -> None:
        """Show a source episode (``reference``: the retrieved micro-demo in it, marked in its rerun replay)."""
        with self._lock:
            lib = self.service.library()
            try:
                row = lib.get_episode(episode_id)
            except LibraryError as e:
                self._say(str(e))
                return
            demos, _ = lib.list_demos(episode_id=episode_id, limit=1 << 31)
            self.shown_episode, self.shown_reference = episode_id, reference
            self.episode_md.content = episode_markdown(row, demos)
            chosen = pick_demos(demos, N_THUMBS)
            self.episode_sheet.image = contact_sheet([self._thumb(lib, d["demo_id"], CAMERA_KEYS[0]) for d in chosen],
                                                     [f"{d['subtask_index'] + 1}: f{d['start']}" for d in chosen])
            self.episode_sheet.visible = bool(chosen)
            can = self.replay is not None and (self.recording_of(episode_id) is not None or bool(row["dataset_path"]))
            self.rerun_button.visible = can
            self.rerun_md.content = "" if can else ("<small>No rerun viewer in this session.</small>"
                                                    if self.replay is None else
                                                    "<small>No rerun recording of this episode and no stored frames "
                                                    "to write one from.</small>")

    def recording_of(self, episode_id: str) -> Path | None:
        """A live ``.rrd`` in the recordings dir whose name holds the episode id (None: none)."""
        if self.recordings_dir is None or not self.recordings_dir.is_dir():
            return None
        found = sorted(p for p in self.recordings_dir.glob("*.rrd") if episode_id in p.stem)
        return found[-1] if found else None

    def _window(self, ref: dict | None) -> tuple[int, int] | None:
        """The retrieved micro-demo's frames: its start to its last waypoint's frame (start + k · chunk rate)."""
        if not ref or ref.get("horizon") is None:
            return None
        b = self.service.builder()
        rate = b.config.rate if b is not None else 1
        return int(ref["start"]), int(ref["start"]) + int(ref["horizon"]) * rate

    def episode_recording(self) -> Path | None:
        """The shown episode's recording: a live one, else one written from its stored frames (cached)."""
        if self.shown_episode is None:
            return None
        rec = self.recording_of(self.shown_episode)
        if rec is not None:
            return rec
        lib = self.service.library()
        cache = (self.recordings_dir or lib.data_dir / "recordings") / "library_episodes"
        ref = self.shown_reference
        return episode_recording(lib, self.shown_episode, cache, self._window(ref), ref and ref.get("demo_id"))

    def open_rerun(self) -> str | None:
        if self.replay is None or self.shown_episode is None:
            return None
        self.rerun_md.content = "<small>Preparing the recording…</small>"
        try:
            rec = self.episode_recording()
            url = self.replay.start(rec)
        except Exception as e:  # no frames, the rerun binary missing, a port clash: say so, keep the panel
            log.exception("retrieval panel: open in rerun failed")
            self.rerun_md.content = f"<small>rerun failed: {html.escape(f'{type(e).__name__}: {e}')}</small>"
            return None
        self.rerun_md.content = replay_markdown(rec.name, url)
        return url

    # --- the embedding map ---------------------------------------------------------------------------------------
    def draw_map(self) -> bool:
        """Redraw the map (query and top-K highlighted when there is a query); False when there is nothing to map."""
        with self._lock:
            try:
                m = self.service.map()
            except (LibraryError, RuntimeError) as e:
                self.map.visible = False
                self._say(str(e))
                return False
            q_xy, top = None, []
            if self.result is not None:
                qid = self.result["query"]["demo_id"]
                try:
                    q_xy = (self.service.project_vector(self.result["vector"]) if "vector" in self.result
                            else self.service.project([qid])[qid])
                except (LibraryError, RuntimeError):
                    q_xy = None
                top = [r["demo_id"] for r in self.result["references"]]
            self.map.image = map_image(m["points"], self.color_by.value, q_xy, top, self._map_title(m))
            self.map.visible = True
            return True

    def _map_title(self, m: dict | None = None) -> str:
        m = m or self.service.map()
        return f"PCA of {len(m['points'])} library vectors · version {m['version']}"

    def _say(self, text: str) -> None:
        self.message.content = f"<small>{html.escape(text)}</small>" if text else ""

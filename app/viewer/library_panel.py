"""The "Library" GUI folder: audit the demonstration library — what it holds, per episode and per subtask.

A summary line (micro-demos / episodes in all and by source), task and source filters, and the episodes of the
filter, newest first, ``PAGE`` at a time ("Prev"/"Next"). The selected episode shows its instruction, a table of
its subtask spans with their micro-demo counts, and a contact sheet of up to 8 of its micro-demos' stored thumbnails
(the first of each subtask, then evenly spaced; caption: subtask and start frame). "Labels" holds one text box per
instruction and "Save labels" (``Library.relabel``); "Delete episode" needs "Confirm delete" ticked. Both are
recorded in the library's history by the store.

The panel talks only to the ``Library``. ``refresh()`` (called by the viewer a few times a second) checks the
library's committed version every ``poll_s`` and reloads when it moved, so an episode saved by the teleop panel, or
changed through the API, shows up within ``poll_s``.
"""

from __future__ import annotations

import html
import logging
import threading
import time

import viser

from app.viewer.library_view import (
    ALL, NO_EPISODES, contact_sheet, episode_label, episode_markdown, filter_rows, page_note, pick_demos,
    summary_markdown,
)
from backend.library.schema import SOURCES
from backend.library import LibraryError
from sim.constants import CAMERA_KEYS

log = logging.getLogger(__name__)

PAGE = 50  # episodes in the dropdown at a time
N_THUMBS = 8


def instruction_box_name(i: int | None) -> str:
    """The text box holding subtask ``i``'s instruction (0-based; None: the episode's global instruction)."""
    return "Instruction" if i is None else f"Subtask {i + 1} instruction"


class LibraryPanel:
    """Args:
    server: the viser server.
    library: a ``backend.library.store.Library``, or a callable returning one (opened on the first refresh).
    poll_s: [s] how often ``refresh`` checks the library's version.
    """

    def __init__(self, server: viser.ViserServer, library, poll_s: float = 2.0):
        self.server, self._library_src, self.poll_s = server, library, poll_s
        self._library = None
        self._lock = threading.RLock()  # GUI callbacks (viser's threads) vs the viewer's refresh thread
        self._polled_at, self._seq = -float("inf"), None
        self.rows: list[dict] = []  # every episode, in add order
        self.offset = 0
        self._labels: dict[str, str] = {}  # dropdown label → episode id
        self._shown_key = None  # (episode id, its row) behind the detail and the label boxes
        gui = server.gui
        self.folder = gui.add_folder("Library")
        with self.folder:
            self.summary = gui.add_markdown("**Library:** –")
            self.task = gui.add_dropdown("Task filter", (ALL,))
            self.source = gui.add_dropdown("Source filter", (ALL, *SOURCES))
            self.refresh_button = gui.add_button("Refresh", icon=viser.Icon.REFRESH)
            self.episode = gui.add_dropdown("Episode", (NO_EPISODES,))
            self.pager = gui.add_button_group("Page", ("Prev", "Next"))
            self.note = gui.add_markdown("")
            self.detail = gui.add_markdown("")
            self.camera = gui.add_dropdown("Thumbnail camera", CAMERA_KEYS)
            self.thumbs = gui.add_image(contact_sheet([], []), label="Micro-demos", format="jpeg", visible=False)
            self.confirm = gui.add_checkbox("Confirm delete", False)
            self.delete_button = gui.add_button("Delete episode", color="red", icon=viser.Icon.TRASH)
            self.message = gui.add_markdown("")
        self.labels_folder = None
        self.label_boxes: dict[int | None, viser.GuiInputHandle] = {}
        self.save_button = None
        for h in (self.task, self.source):
            h.on_update(lambda _: self._filter_changed())
        self.episode.on_update(lambda _: self._show_selected())
        self.camera.on_update(lambda _: self._show_selected(force=True))
        self.refresh_button.on_click(lambda _: self.refresh(force=True))
        self.pager.on_click(lambda e: self._turn(-PAGE if e.target.value == "Prev" else PAGE))
        self.delete_button.on_click(lambda _: self.delete_selected())

    # --- library -----------------------------------------------------------------------------------------------
    def library(self):
        if self._library is None:
            src = self._library_src
            self._library = src() if callable(src) else src
        return self._library

    def refresh(self, force: bool = False) -> None:
        """Reload when the library's committed version moved (checked at most every ``poll_s`` unless ``force``)."""
        now = time.monotonic()
        if not force and now - self._polled_at < self.poll_s:
            return
        self._polled_at = now
        with self._lock:
            try:
                seq = self.library().snapshot().seq
                if force or seq != self._seq:
                    self._reload()
                    self._seq = seq
            except Exception as e:  # shown in the panel; the next poll retries
                log.exception("library panel: refresh failed")
                self._say(f"library unavailable: {type(e).__name__}: {e}")

    def _reload(self) -> None:
        self.rows, _ = self.library().list_episodes(limit=1 << 31)
        self.summary.content = summary_markdown(self.rows)
        tasks = (ALL, *sorted({r["task"] for r in self.rows}))
        if tuple(self.task.options) != tasks:
            self.task.options = tasks
        self._fill_episodes()

    def _fill_episodes(self) -> None:
        """The current page of the filtered episodes into the dropdown; keeps the selection if it is still there,
        else (and when the newest was selected) selects the newest."""
        matching = filter_rows(self.rows, self.task.value, self.source.value)
        self.offset = max(0, min(self.offset, (len(matching) - 1) // PAGE * PAGE))
        page = matching[self.offset:self.offset + PAGE]
        self._labels = {episode_label(r): r["episode_id"] for r in page}
        options = tuple(self._labels) or (NO_EPISODES,)
        old_options, old = tuple(self.episode.options), self.episode.value
        follow_newest = old == old_options[0]
        if options != old_options:
            self.episode.options = options  # selects options[0] if the old value is gone
            if follow_newest and self.episode.value != options[0]:
                self.episode.value = options[0]
        self.note.content = page_note(self.offset, len(page), len(matching))
        self._show_selected()

    def _filter_changed(self) -> None:
        with self._lock:
            self.offset = 0
            self._fill_episodes()

    def _turn(self, delta: int) -> None:
        with self._lock:
            self.offset = max(0, self.offset + delta)
            self._fill_episodes()

    # --- the selected episode ----------------------------------------------------------------------------------
    def selected(self) -> dict | None:
        eid = self._labels.get(self.episode.value)
        return next((r for r in self.rows if r["episode_id"] == eid), None)

    def _show_selected(self, force: bool = False) -> None:
        with self._lock:
            row = self.selected()
            key = None if row is None else (row["episode_id"], repr(sorted(row.items())))
            if key == self._shown_key and not force:
                return
            self._shown_key = key
            self._clear_labels()
            self.confirm.value = False
            self.delete_button.disabled = self.camera.disabled = row is None
            if row is None:
                self.detail.content, self.thumbs.visible = "", False
                return
            lib = self.library()
            demos, _ = lib.list_demos(episode_id=row["episode_id"], limit=1 << 31)
            self.detail.content = episode_markdown(row, demos)
            chosen = pick_demos(demos, N_THUMBS)
            jpegs = [self._thumbnail(d["demo_id"]) for d in chosen]
            self.thumbs.image = contact_sheet(jpegs, [f"{d['subtask_index'] + 1}: f{d['start']}" for d in chosen])
            self.thumbs.visible = bool(chosen)
            self._show_labels(row)

    def _thumbnail(self, demo_id: str) -> bytes | None:
        try:
            return self.library().image(demo_id, self.camera.value)
        except LibraryError:  # a micro-demo without that camera
            return None

    def _show_labels(self, row: dict) -> None:
        gui = self.server.gui
        with self.folder:  # between the thumbnails and "Confirm delete"
            self.labels_folder = gui.add_folder("Labels", order=self.thumbs.order + 0.5)
        with self.labels_folder:
            self.label_boxes = {None: gui.add_text(instruction_box_name(None), row["instruction"])}
            for i, s in enumerate(row["subtasks"]):
                self.label_boxes[i] = gui.add_text(instruction_box_name(i), s["instruction"], hint=s["name"])
            self.save_button = gui.add_button("Save labels", color="green", icon=viser.Icon.DEVICE_FLOPPY)
        self.save_button.on_click(lambda _: self.save_labels())

    def _clear_labels(self) -> None:
        if self.labels_folder is not None:
            self.labels_folder.remove()
        self.labels_folder, self.label_boxes, self.save_button = None, {}, None

    # --- edits -------------------------------------------------------------------------------------------------
    def save_labels(self) -> dict | None:
        """Relabel the selected episode with the edited text boxes; returns the updated row (None: nothing done)."""
        with self._lock:
            row = self.selected()
            if row is None:
                return None
            subtasks = {i: {"instruction": box.value.strip()} for i, box in self.label_boxes.items()
                        if i is not None and box.value.strip() != row["subtasks"][i]["instruction"]}
            instruction = self.label_boxes[None].value.strip()
            instruction = instruction if instruction != row["instruction"] else None
            if not subtasks and instruction is None:
                self._say("No label changed.")
                return None
            try:
                new = self.library().relabel(row["episode_id"], subtasks, instruction)
            except LibraryError as e:
                self._say(f"Relabel refused: {e}")
                return None
            self._say(f"Saved {len(subtasks) + (instruction is not None)} label(s) of {row['episode_id']}.")
            self.refresh(force=True)
            return new

    def delete_selected(self) -> int | None:
        """Delete the selected episode if "Confirm delete" is ticked; returns the micro-demos deleted."""
        with self._lock:
            row = self.selected()
            if row is None:
                return None
            if not self.confirm.value:
                self._say("Tick “Confirm delete” first.")
                return None
            try:
                n = self.library().delete_episode(row["episode_id"])
            except LibraryError as e:
                self._say(f"Delete failed: {e}")
                return None
            self._say(f"Deleted {row['episode_id']} ({n} micro-demos).")
            self.refresh(force=True)
            return n

    def _say(self, text: str) -> None:
        self.message.content = f"<small>{html.escape(text)}</small>"

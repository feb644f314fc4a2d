"""The viser GUI panel: task/seed controls, Run expert / Stop, instruction and subtask status, camera images."""

from __future__ import annotations

import cv2
import numpy as np
import viser

from backend.library.partitions import SEED_MAX
from backend.runtime import ExpertSession, Snapshot

CAMERA_LABELS = {"overhead": "Overhead camera", "wrist_left": "Left wrist camera", "wrist_right": "Right wrist camera"}
DISPLAY_WIDTH = {"overhead": 336, "wrist_left": 192, "wrist_right": 192}  # [px] shown width per camera
PLACEHOLDER = np.full((96, 128, 3), 40, np.uint8)


def display_image(img: np.ndarray, width: int) -> np.ndarray:
    """Upscale a small camera image for the panel (the browser would not scale it up)."""
    h, w = img.shape[:2]
    if w >= width:
        return img
    return cv2.resize(img, (width, round(h * width / w)), interpolation=cv2.INTER_LINEAR)


def subtask_line(s: Snapshot) -> str:
    """E.g. "Subtask 2/3: grasp the red cube with the right gripper" (the last one, marked done, once all are)."""
    n = len(s.subtasks)
    if n == 0:
        return "Subtask –"
    if s.subtask_index >= n:
        return f"Subtask {n}/{n} done: {s.subtasks[-1]}"
    return f"Subtask {s.subtask_index + 1}/{n}: {s.subtasks[s.subtask_index]}"


def status_line(s: Snapshot) -> str:
    if s.status == "error":
        return f"error: {s.error}"
    parts = [s.status]
    if s.max_steps:
        parts.append(f"step {s.step}/{s.max_steps}")
    if s.status in ("running", "done", "stopped") and s.ticks_per_s:
        parts.append(f"{s.ticks_per_s:.0f} steps/s")
    if s.success:
        parts.append("success")
    elif s.failure:
        parts.append(f"failed: {s.failure}")
    return " · ".join(parts)


def status_markdown(s: Snapshot) -> str:
    task = f"{s.task} (seed {s.seed})" if s.task else "no task loaded"
    instr = s.instruction or "–"
    return (
        f"**Task:** {task}  \n**Instruction:** {instr}  \n**{subtask_line(s)}**  \n"
        f"<small>Status: {status_line(s)}</small>"
    )


class ControlPanel:
    """GUI controls bound to an ``ExpertSession``; ``refresh(snapshot)`` redraws the status and images of whichever
    session is live. Run expert claims the sim (its owner ends teleop)."""

    def __init__(self, server: viser.ViserServer, session: ExpertSession, tasks: list[str], task: str, seed: int = 0):
        self.session = session
        gui = server.gui
        with gui.add_folder("Expert"):
            self.task = gui.add_dropdown("Task", tasks, initial_value=task)
            self.seed = gui.add_number("Seed", int(seed), min=0, max=SEED_MAX, step=1)
            self.run_button = gui.add_button("Run expert", color="green", icon=viser.Icon.PLAYER_PLAY)
            self.stop_button = gui.add_button("Stop", color="red", icon=viser.Icon.PLAYER_STOP)
        self.status = gui.add_markdown(status_markdown(Snapshot()))
        self.images: dict[str, viser.GuiImageHandle] = {}
        with gui.add_folder("Cameras"):
            for key, label in CAMERA_LABELS.items():
                self.images[key] = gui.add_image(PLACEHOLDER, label=label, format="jpeg", jpeg_quality=85)
        self._shown_frame = -1
        self._shown_text = ""

        self.run_button.on_click(lambda _: self.session.run(*self.selection()))
        self.stop_button.on_click(lambda _: self.session.stop_run())
        self.task.on_update(lambda _: self.session.load(*self.selection()))
        self.seed.on_update(lambda _: None if self.session.snapshot().active else self.session.load(
            *self.selection()))

    def selection(self) -> tuple[str, int]:
        """The task and seed chosen in the panel (what Run expert, and Start teleop, load)."""
        return self.task.value, min(max(0, int(self.seed.value)), SEED_MAX)

    def refresh(self, s: Snapshot) -> None:
        text = status_markdown(s)
        if text != self._shown_text:
            self.status.content = text
            self._shown_text = text
        if s.frame != self._shown_frame:
            self._shown_frame = s.frame
            for key, handle in self.images.items():
                if key in s.images:
                    handle.image = display_image(s.images[key], DISPLAY_WIDTH.get(key, 256))

"""Pydantic request/response models of the library API (``backend/api/routers/library.py``).

``EpisodeIn`` mirrors ``backend.library.schema.EpisodeData`` with arrays as nested lists and camera frames as base64
JPEG/PNG strings; it checks shapes, frame counts and subtask spans at the edge, so a malformed payload is a 422 that
names what is wrong ("actions: expected shape (T, 14), got (5, 13)").
"""

from __future__ import annotations

import base64
import binascii
import uuid
from datetime import datetime
from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, Field, PrivateAttr, field_validator, model_validator

from backend.api.schemas.span import MAX_FRAMES, REQUEST_CONFIG, Int, SubtaskSpan
from backend.library.images import decode_image
from backend.library.partitions import LIBRARY, PARTITIONS, SEED_MAX
from backend.library.schema import FPS, SOURCES, TELEOP, EpisodeData
from backend.library.validation import EPISODE_ID_RE, span_error
from sim.constants import ACTION_DIM, PROPRIO_DIM

Partition = Literal[PARTITIONS]
Source = Literal[SOURCES]
CAMERA_RE = r"^[a-z][a-z0-9_]{0,63}$"
EXPORT_NAME_RE = r"^[A-Za-z0-9][A-Za-z0-9._-]{0,127}$"
MAX_CAMERAS = 8
MAX_SUBTASKS = 1000
MAX_FRAME_CHARS = 8 * 1024 * 1024  # one base64 camera frame
TASK_NAME = r"^[A-Za-z][A-Za-z0-9_]{0,199}$"

VALUE_MAX = 1e6  # |a number| in a per-frame array: radians, metres, 0..1 gripper openings; far beyond any of them


def _rows(*shape: int) -> dict:
    """The JSON schema of one frame's nested array of ``shape`` (what ``_array`` checks, stated for clients)."""
    item: dict = {"type": "number", "minimum": -VALUE_MAX, "maximum": VALUE_MAX}
    for d in reversed(shape):
        item = {"type": "array", "items": item, "minItems": d, "maxItems": d}
    return item


Frame = Annotated[str, Field(min_length=1, max_length=MAX_FRAME_CHARS)]
EpisodeId = Annotated[str, Field(pattern=EPISODE_ID_RE.pattern)]


def _array(value, name: str, shape: tuple) -> np.ndarray:
    """Nested lists → float32 array of ``shape`` (None = any length), or a ValueError that says what is wrong."""
    want = "(" + ", ".join("T" if d is None else str(d) for d in shape) + ")"
    try:
        arr = np.asarray(value, dtype=np.float32)
    except ValueError:
        raise ValueError(f"{name}: ragged nested lists, expected shape {want}") from None
    if arr.ndim != len(shape) or any(d is not None and d != a for d, a in zip(shape, arr.shape)):
        raise ValueError(f"{name}: expected shape {want}, got {tuple(arr.shape)}")
    if not len(arr):
        raise ValueError(f"{name}: no frames")
    if len(arr) > MAX_FRAMES:
        raise ValueError(f"{name}: {len(arr)} frames, at most {MAX_FRAMES}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name}: non-finite values")
    if np.abs(arr).max() > VALUE_MAX:
        raise ValueError(f"{name}: values beyond ±{VALUE_MAX:g}")
    return arr


class EpisodeIn(BaseModel):
    """A recorded episode (e.g. teleoperated), as ``POST /api/library/episodes`` takes it.

    What the schema cannot state and the server checks (422 naming the field): every per-frame array has the same
    T as ``actions``; the subtask spans lie inside [0, T), in order, without overlap; the task is registered; each
    image decodes (JPEG/PNG) and all frames of a camera have one size.
    """

    model_config = REQUEST_CONFIG

    episode_id: EpisodeId | None = Field(None, description="unique id; omitted: the server assigns 'teleop-<hex>'")
    task: str = Field(pattern=TASK_NAME, description="a registered task name (GET /api/tasks)")
    source: Source = TELEOP
    partition: Partition = LIBRARY
    instruction: str = Field(min_length=1, max_length=2000)
    subtasks: list[SubtaskSpan] = Field(max_length=MAX_SUBTASKS,
                                        description="ordered, non-overlapping spans inside [0, T)")
    # Shapes are checked by ``_array`` (one message per field, not one per frame) and stated in the schema.
    actions: list[list[float]] = Field(min_length=1, max_length=MAX_FRAMES, json_schema_extra={
        "items": _rows(ACTION_DIM)}, description="(T, 14) operator/expert labels")
    proprio: list[list[float]] = Field(min_length=1, max_length=MAX_FRAMES, json_schema_extra={
        "items": _rows(PROPRIO_DIM)}, description="(T, 14) before each action")
    gripper_pos: list[list[list[float]]] = Field(min_length=1, max_length=MAX_FRAMES, json_schema_extra={
        "items": _rows(2, 3)}, description="(T, 2, 3) [m], robot base frame (left, right)")
    executed: list[list[float]] | None = Field(None, min_length=1, max_length=MAX_FRAMES, json_schema_extra={
        "items": _rows(ACTION_DIM)}, description="(T, 14) what the robot was sent; omitted: the labels")
    images: dict[str, Annotated[list[Frame], Field(min_length=1, max_length=MAX_FRAMES)]] | None = Field(
        None, max_length=MAX_CAMERAS, json_schema_extra={"propertyNames": {"pattern": CAMERA_RE}},
        description="camera key → T base64 JPEG/PNG frames (a 'data:image/...;base64,' prefix is allowed); "
                    "omitted: no images (and micro-demos without images)")
    seed: Int | None = Field(None, ge=0, le=SEED_MAX, description="the simulator seed the episode started from")
    success: bool = True
    fps: Int = Field(FPS, ge=1, le=1000)

    _frames: dict[str, np.ndarray] = PrivateAttr(default_factory=dict)

    @field_validator("task")
    @classmethod
    def _registered(cls, v):  # not an enum in the schema: tasks are a registry that code may extend
        from sim.tasks import REGISTRY

        if v not in REGISTRY:
            raise ValueError(f"task: unknown task {v!r}; known: {sorted(REGISTRY)}")
        return v

    @field_validator("actions", "executed")
    @classmethod
    def _t_by_action_dim(cls, v, info):
        if v is not None:
            _array(v, info.field_name, (None, ACTION_DIM))
        return v

    @field_validator("proprio")
    @classmethod
    def _t_by_proprio_dim(cls, v):
        _array(v, "proprio", (None, PROPRIO_DIM))
        return v

    @field_validator("gripper_pos")
    @classmethod
    def _t_by_2_by_3(cls, v):
        _array(v, "gripper_pos", (None, 2, 3))
        return v

    @field_validator("images")
    @classmethod
    def _camera_keys(cls, v):
        import re

        for cam in v or {}:
            if not re.match(CAMERA_RE, cam):
                raise ValueError(f"images: camera key {cam!r} must match {CAMERA_RE}")
        return v

    @model_validator(mode="after")
    def _consistent(self) -> "EpisodeIn":
        t = len(self.actions)
        for name in ("proprio", "gripper_pos", "executed"):
            v = getattr(self, name)
            if v is not None and len(v) != t:
                raise ValueError(f"{name}: {len(v)} frames, actions have T = {t}")
        err = span_error(self.subtasks, t)  # start >= 0 is already checked by SubtaskSpan
        if err:
            raise ValueError(err)
        self._frames = {cam: self._decode(cam, frames, t) for cam, frames in (self.images or {}).items()}
        return self

    @staticmethod
    def _decode(cam: str, frames: list[str], t: int) -> np.ndarray:
        if len(frames) != t:
            raise ValueError(f"images[{cam!r}]: {len(frames)} frames, actions have T = {t}")
        out = []
        for i, s in enumerate(frames):
            if s.startswith("data:"):
                s = s.partition(",")[2]
            try:
                data = base64.b64decode(s, validate=True)
            except (binascii.Error, ValueError):
                raise ValueError(f"images[{cam!r}][{i}]: not valid base64") from None
            try:
                img = decode_image(data)
            except ValueError as e:
                raise ValueError(f"images[{cam!r}][{i}]: {e}") from None
            if out and img.shape != out[0].shape:
                raise ValueError(f"images[{cam!r}][{i}]: size {img.shape[1]}x{img.shape[0]} differs from frame 0 "
                                 f"({out[0].shape[1]}x{out[0].shape[0]})")
            out.append(img)
        return np.stack(out)

    def to_episode(self) -> EpisodeData:
        return EpisodeData(
            episode_id=self.episode_id or f"teleop-{uuid.uuid4().hex[:12]}", task=self.task, source=self.source,
            partition=self.partition, instruction=self.instruction,
            subtasks=[s.to_record() for s in self.subtasks],
            actions=np.asarray(self.actions, np.float32), proprio=np.asarray(self.proprio, np.float32),
            gripper_pos=np.asarray(self.gripper_pos, np.float32), images=dict(self._frames),
            executed=None if self.executed is None else np.asarray(self.executed, np.float32), seed=self.seed,
            success=self.success, fps=self.fps,
        )

    @classmethod
    def from_episode(cls, ep: EpisodeData, image_format: str = "JPEG") -> "EpisodeIn":
        """The payload a client would send for ``ep`` (tests, the teleop UI)."""
        import io

        from PIL import Image

        def b64(frame: np.ndarray) -> str:
            buf = io.BytesIO()
            Image.fromarray(frame).save(buf, format=image_format)
            return base64.b64encode(buf.getvalue()).decode()

        return cls(
            episode_id=ep.episode_id, task=ep.task, source=ep.source, partition=ep.partition,
            instruction=ep.instruction, subtasks=[SubtaskSpan.of(s) for s in ep.subtasks],
            actions=ep.actions.tolist(), proprio=ep.proprio.tolist(), gripper_pos=ep.gripper_pos.tolist(),
            executed=None if ep.executed is None else ep.executed.tolist(),
            images={cam: [b64(f) for f in frames] for cam, frames in ep.images.items()},
            seed=None if ep.seed is None else int(ep.seed),
            success=bool(ep.success), fps=int(ep.fps),
        )


class SubtaskLabel(BaseModel):
    """One subtask's new name and/or instruction (at least one of them: ``minProperties`` 2 with ``index``)."""

    model_config = REQUEST_CONFIG | {"json_schema_extra": {"minProperties": 2}}

    index: Int = Field(ge=0, le=MAX_SUBTASKS - 1, description="which subtask of the episode (0-based); "
                                                                "one past the episode's last is a 422")
    name: str = Field(None, min_length=1, max_length=200)
    instruction: str = Field(None, min_length=1, max_length=2000)

    @model_validator(mode="after")
    def _something(self) -> "SubtaskLabel":
        if self.name is None and self.instruction is None:
            raise ValueError(f"subtasks: entry for index {self.index} changes neither name nor instruction")
        return self


class RelabelRequest(BaseModel):
    """``PATCH /api/library/episodes/{id}``: new subtask names/instructions and/or a new global instruction (at
    least one: ``minProperties`` 1, ``subtasks`` ``minItems`` 1; each index once)."""

    model_config = REQUEST_CONFIG | {"json_schema_extra": {"minProperties": 1}}

    subtasks: list[SubtaskLabel] = Field(default_factory=list, min_length=1, max_length=MAX_SUBTASKS)
    instruction: str = Field(None, min_length=1, max_length=2000)

    @model_validator(mode="after")
    def _something(self) -> "RelabelRequest":
        if not self.subtasks and self.instruction is None:
            raise ValueError("nothing to relabel: give 'subtasks' and/or 'instruction'")
        idx = [s.index for s in self.subtasks]
        if len(set(idx)) != len(idx):
            raise ValueError(f"subtasks: an index appears twice ({idx})")
        return self


class ExportRequest(BaseModel):
    """``POST /api/library/export``: which episodes (default all, or by partition/task, or by id, each once) and a
    name."""

    model_config = REQUEST_CONFIG

    name: str | None = Field(None, pattern=EXPORT_NAME_RE,
                      description="directory under <data dir>/exports; omitted: 'library-<UTC time>'")
    partition: Partition | None = None
    task: str | None = Field(None, max_length=200)
    episode_ids: list[EpisodeId] | None = Field(None, min_length=1, max_length=100_000,
                                         json_schema_extra={"uniqueItems": True})

    @field_validator("episode_ids")
    @classmethod
    def _once(cls, v):
        if v is not None and len(set(v)) != len(v):
            raise ValueError("episode_ids: an id appears twice")
        return v


# --- responses -------------------------------------------------------------------------------------------------------


class DemoSummary(BaseModel):
    demo_id: str = Field(description="'<episode_id>/<subtask_index>/<start>'")
    episode_id: str
    task: str
    partition: str
    source: str
    global_instruction: str
    subtask_name: str
    subtask_instruction: str
    subtask_index: int
    start: int = Field(description="first frame of the window in the source episode")
    horizon: int = Field(description="k: actions and waypoints in the chunk")
    phase: float = Field(description="position of the window in its subtask, 0..1")
    action_text: str
    dataset_path: str | None = Field(description="where the source episode's frames live, relative to the data dir")
    episode_index: int | None = Field(description="the episode's index in that dataset (LeRobot v3)")
    has_vector: bool = Field(description="whether the retriever's embedding is set")


class DemoPage(BaseModel):
    items: list[DemoSummary]
    total: int = Field(description="items matching the filters")
    offset: int
    limit: int


class DemoDetail(DemoSummary):
    proprio: list[float] = Field(description="(14,)")
    actions: list[list[float]] = Field(description="(k, 14)")
    waypoints: list[list[list[float]]] = Field(description="(k, 2, 3), normalised to [0, 1]")
    thumbnails: dict[str, str] = Field(description="camera → base64 JPEG thumbnail")
    cameras: list[str] = Field(description="the cameras with an image, sorted (for the images endpoint)")
    image_urls: dict[str, str] = Field(description="camera → URL of the thumbnail (add ?full=true for the image)")
    images: dict[str, str] | None = Field(None, description="camera → base64 JPEG at the window start (?images=true)")


class EpisodeInfo(BaseModel):
    episode_id: str
    task: str
    source: str
    partition: str
    instruction: str
    subtasks: list[SubtaskSpan]
    length: int = Field(description="frames")
    n_demos: int
    success: bool
    seed: int | None
    fps: int
    created_at: datetime
    dataset_path: str | None
    dataset_format: str | None = Field(description="'npz' (kept by the library), 'lerobot_v3', or None")
    episode_index: int | None


class EpisodePage(BaseModel):
    items: list[EpisodeInfo]
    total: int
    offset: int
    limit: int


class AddEpisodeResponse(BaseModel):
    episode_id: str
    n_demos: int
    version: int = Field(description="history entry (commit) of the add")
    dataset_path: str | None


class DeleteResponse(BaseModel):
    episode_id: str
    n_demos: int = Field(description="micro-demos deleted")
    version: int


class ExportResponse(BaseModel):
    path: str = Field(description="the LeRobot v3 dataset written")
    n_episodes: int
    episode_ids: list[str]


class CountRow(BaseModel):
    count: int
    partition: str | None = None
    task: str | None = None
    subtask_name: str | None = None


class LibraryStats(BaseModel):
    n_demos: int
    n_episodes: int
    n_vectors: int
    demos_by_partition: list[CountRow]
    demos_by_task: list[CountRow]
    demos_by_subtask: list[CountRow]
    episodes_by_partition: list[CountRow]
    episodes_by_task: list[CountRow]
    size_bytes: int = Field(description="the library on disk (tables, all versions, kept frames)")
    frames_bytes: int
    version: int = Field(description="the latest history entry")


class HistoryEntry(BaseModel):
    seq: int
    at: datetime
    op: str = Field(description="create | add | relabel | delete | set_vectors | compact | recover")
    episode_id: str | None
    note: str
    demos_version: int = Field(description="LanceDB version of the micro-demo table after the operation")
    episodes_version: int
    n_demos: int
    n_episodes: int


class HistoryList(BaseModel):
    entries: list[HistoryEntry] = Field(description="newest first")

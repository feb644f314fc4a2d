"""Min–max normalisation fitted on the training split, saved as JSON: one ``Bounds`` box per key.

    stats = NormStats.fit(actions=[ep.actions for ep in train], proprio=[ep.proprio for ep in train])
    box = WorkspaceBounds.fit([ep.gripper_pos for ep in train])       # (T, 2, 3) arrays [m], robot base frame
    u = box.normalize(points)                                         # (..., 3) → [0, 1], clipped outside
    stats.save("norm_stats.json"); box.save("workspace.json")         # the library's two statistics files

``Bounds`` is the one concept: per-dimension low/high of a set of (…, D) arrays, ``normalize`` to [0, 1] (clipped)
and back. ``NormStats`` holds the bounds of the 14-dim actions and proprioception (the text-action codec quantises
them into bins, ``models.text_actions``); ``WorkspaceBounds`` is one 3-D box for both grippers with a margin (the
micro-demos' waypoints). The per-feature mean/std/quantiles LeRobot writes to ``meta/stats.json``
(``backend.library.lerobot.stats``) are a different thing: descriptive statistics in LeRobot's own format, which no
model here normalises with.

A data-format leaf (numpy only, no torch and no backend import), importable from any layer.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

MIN_WIDTH = 1e-8  # a constant dimension still maps to 0 instead of dividing by zero


@dataclass
class Bounds:
    """Per-dimension minimum and maximum (D,) of one key, e.g. over the training split.

    Args:
        low / high: (D,) corners; high >= low everywhere.
    """

    low: np.ndarray
    high: np.ndarray

    def __post_init__(self):
        self.low = np.asarray(self.low, np.float64).reshape(-1)
        self.high = np.asarray(self.high, np.float64).reshape(-1)
        if self.low.shape != self.high.shape:
            raise ValueError(f"low {self.low.shape} and high {self.high.shape} differ in shape")
        if not (np.all(np.isfinite(self.low)) and np.all(np.isfinite(self.high))):
            raise ValueError("bounds must be finite")
        if np.any(self.high < self.low):
            raise ValueError(f"high {self.high} is below low {self.low}")

    @classmethod
    def fit(cls, arrays, margin: float = 0.0) -> "Bounds":
        """``arrays``: iterable of (..., D) arrays (one per episode); ``margin`` is added on every side."""
        arrays = [np.asarray(a, np.float64) for a in arrays]
        if not arrays:
            raise ValueError("cannot fit bounds on no arrays")
        flat = np.concatenate([a.reshape(-1, a.shape[-1]) for a in arrays])
        if not len(flat) or not np.all(np.isfinite(flat)):
            raise ValueError("cannot fit bounds on empty or non-finite values")
        return cls(flat.min(0) - margin, flat.max(0) + margin)

    @property
    def dims(self) -> int:
        return len(self.low)

    @property
    def width(self) -> np.ndarray:
        return np.maximum(self.high - self.low, MIN_WIDTH)

    def normalize(self, x) -> np.ndarray:
        """(..., D) values → (..., D) in [0, 1] (values outside the box are clipped to its faces), float64."""
        return np.clip((np.asarray(x, np.float64) - self.low) / self.width, 0.0, 1.0)

    def denormalize(self, u) -> np.ndarray:
        """(..., D) in [0, 1] → values, float64."""
        return self.low + np.asarray(u, np.float64) * self.width

    def to_json(self) -> dict:
        return {"low": self.low.tolist(), "high": self.high.tolist()}

    @classmethod
    def from_json(cls, d: dict) -> "Bounds":
        return cls(d["low"], d["high"])


def _save(path, d: dict) -> None:
    Path(path).write_text(json.dumps(d, indent=1) + "\n")


def _load(path) -> dict:
    return json.loads(Path(path).read_text())


@dataclass
class NormStats:
    """Training-split min–max bounds of the actions and the proprioception; saved and loaded as JSON
    ``{"action": {"low", "high"}, "proprio": {"low", "high"}, "meta": {...}}``."""

    action: Bounds
    proprio: Bounds
    meta: dict = field(default_factory=dict)  # e.g. which episodes/partition they were fitted on

    @classmethod
    def fit(cls, actions, proprio, meta: dict | None = None) -> "NormStats":
        """``actions``/``proprio``: iterables of (T, D) arrays (one per training episode)."""
        return cls(Bounds.fit(actions), Bounds.fit(proprio), dict(meta or {}))

    def to_json(self) -> dict:
        return {"action": self.action.to_json(), "proprio": self.proprio.to_json(), "meta": self.meta}

    @classmethod
    def from_json(cls, d: dict) -> "NormStats":
        return cls(Bounds.from_json(d["action"]), Bounds.from_json(d["proprio"]), d.get("meta", {}))

    def save(self, path) -> None:
        _save(path, self.to_json())

    @classmethod
    def load(cls, path) -> "NormStats":
        return cls.from_json(_load(path))


@dataclass
class WorkspaceBounds(Bounds):
    """The box [m] both grippers move in (robot base frame, axes x, y, z), to normalise 3-D waypoints to [0, 1];
    saved and loaded as JSON ``{"low", "high", "meta"}``.

    One box for both grippers, so left and right waypoints stay comparable; ``fit``'s margin keeps points of held-out
    episodes just outside the training range from piling up on the faces.

    Args:
        low / high: (3,) corners, high > low on every axis.
        meta: where they came from (partition, episode count).
    """

    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        super().__post_init__()
        if self.dims != 3 or not np.all(self.high > self.low):
            raise ValueError(f"workspace high {self.high} must exceed low {self.low} on each of 3 axes")

    @classmethod
    def fit(cls, positions, margin: float = 0.02, meta: dict | None = None) -> "WorkspaceBounds":
        """``positions``: iterable of (..., 3) arrays (e.g. each training episode's (T, 2, 3) ``gripper_pos``);
        ``margin`` [m] is added on every side."""
        box = Bounds.fit(positions, margin)
        return cls(box.low, box.high, dict(meta or {}))

    def normalize(self, points) -> np.ndarray:
        """(..., 3) [m] → (..., 3) in [0, 1], float32 (points outside the box are clipped to its faces)."""
        return super().normalize(points).astype(np.float32)

    def denormalize(self, u) -> np.ndarray:
        return super().denormalize(u).astype(np.float32)

    def to_json(self) -> dict:
        return super().to_json() | {"meta": self.meta}

    @classmethod
    def from_json(cls, d: dict) -> "WorkspaceBounds":
        return cls(d["low"], d["high"], d.get("meta", {}))

    def save(self, path) -> None:
        _save(path, self.to_json())

    @classmethod
    def load(cls, path) -> "WorkspaceBounds":
        return cls.from_json(_load(path))


__all__ = ["Bounds", "NormStats", "WorkspaceBounds"]

"""Workspace bounds: the box the grippers move in, fitted on training episodes, to normalise 3D waypoints to [0, 1].

    bounds = WorkspaceBounds.fit([ep.gripper_pos for ep in train])     # (T, 2, 3) arrays [m], robot base frame
    bounds.save("workspace.json"); bounds = WorkspaceBounds.load("workspace.json")
    u = bounds.normalize(points)                                        # (..., 3) → [0, 1], clipped outside

One box for both grippers (per axis x, y, z), so left and right waypoints stay comparable; a small margin keeps
points of held-out episodes just outside the training range from piling up on the faces.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


@dataclass
class WorkspaceBounds:
    """Axis-aligned box [m] in the robot base frame.

    Args:
        low / high: (3,) corners.
        meta: where they came from (partition, episode count).
    """

    low: np.ndarray
    high: np.ndarray
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        self.low = np.asarray(self.low, np.float64).reshape(3)
        self.high = np.asarray(self.high, np.float64).reshape(3)
        if not np.all(self.high > self.low):
            raise ValueError(f"workspace high {self.high} must exceed low {self.low} on every axis")

    @classmethod
    def fit(cls, positions, margin: float = 0.02, meta: dict | None = None) -> "WorkspaceBounds":
        """``positions``: iterable of (..., 3) arrays (e.g. each training episode's (T, 2, 3) ``gripper_pos``);
        ``margin`` [m] is added on every side."""
        pts = np.concatenate([np.asarray(p, np.float64).reshape(-1, 3) for p in positions])
        if not len(pts) or not np.all(np.isfinite(pts)):
            raise ValueError("need finite gripper positions to fit workspace bounds")
        return cls(pts.min(0) - margin, pts.max(0) + margin, dict(meta or {}))

    def normalize(self, points) -> np.ndarray:
        """(..., 3) [m] → (..., 3) in [0, 1] (points outside the box are clipped to its faces)."""
        u = (np.asarray(points, np.float64) - self.low) / (self.high - self.low)
        return np.clip(u, 0.0, 1.0).astype(np.float32)

    def denormalize(self, u) -> np.ndarray:
        return (self.low + np.asarray(u, np.float64) * (self.high - self.low)).astype(np.float32)

    def to_json(self) -> dict:
        return {"low": self.low.tolist(), "high": self.high.tolist(), "meta": self.meta}

    @classmethod
    def from_json(cls, d: dict) -> "WorkspaceBounds":
        return cls(d["low"], d["high"], d.get("meta", {}))

    def save(self, path) -> None:
        Path(path).write_text(json.dumps(self.to_json(), indent=1) + "\n")

    @classmethod
    def load(cls, path) -> "WorkspaceBounds":
        return cls.from_json(json.loads(Path(path).read_text()))


__all__ = ["WorkspaceBounds"]

"""Rotation helpers shared by the teleop entry points (the viser panel's gizmos and the HTTP API)."""

from __future__ import annotations

import numpy as np


def quat_to_matrix(wxyz) -> np.ndarray:
    """Unit quaternion (w, x, y, z) → 3×3 rotation matrix (the input is normalized first)."""
    w, x, y, z = np.asarray(wxyz, float) / np.linalg.norm(wxyz)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


__all__ = ["quat_to_matrix"]

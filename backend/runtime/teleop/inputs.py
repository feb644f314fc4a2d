"""OperatorInputs: the operator's latest gripper targets and gripper commands, set from any thread (a gizmo's
``on_update``, an HTTP request) and handed to the ``sim.teleop.TeleopController`` once per tick; only the newest
value of each counts."""

from __future__ import annotations

import threading

import numpy as np

from sim.constants import ARMS


class OperatorInputs:
    def __init__(self):
        self._lock = threading.Lock()
        self._pending: dict[str, dict] = {}  # arm → pending operator input {"pos", "rot", "grip"}

    def set_target(self, arm: str, pos, rot=None) -> None:
        """Gripper-site target for ``arm``: pos [m] (3 finite numbers), rot a 3×3 matrix or None: keep."""
        p = np.asarray(pos, float)
        if arm not in ARMS:
            raise ValueError(f"unknown arm {arm!r}; expected one of {ARMS}")
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"target position must be 3 finite numbers, got {pos!r}")
        r = None if rot is None else np.asarray(rot, float)
        if r is not None and (r.shape != (3, 3) or not np.all(np.isfinite(r))):
            raise ValueError("target rotation must be a finite 3x3 matrix")
        with self._lock:
            self._pending.setdefault(arm, {}).update(pos=p, rot=r)

    def set_gripper(self, arm: str, opening: float) -> None:
        """Gripper command for ``arm``: 0 (closed) .. 1 (open); clipped to that range."""
        if arm not in ARMS:
            raise ValueError(f"unknown arm {arm!r}; expected one of {ARMS}")
        if not np.isfinite(opening):
            raise ValueError(f"gripper opening must be finite, got {opening!r}")
        with self._lock:
            self._pending.setdefault(arm, {})["grip"] = float(np.clip(opening, 0.0, 1.0))

    def clear(self) -> None:
        """Forget what is pending (at a reset the targets jump back to the grippers)."""
        with self._lock:
            self._pending.clear()

    def apply(self, ctl) -> None:
        """Hand what is pending to the controller ``ctl`` and forget it."""
        with self._lock:
            inputs, self._pending = self._pending, {}
        for arm, inp in inputs.items():
            if "pos" in inp:
                ctl.set_target(arm, inp["pos"], rot=inp["rot"])
            if "grip" in inp:
                ctl.set_gripper(arm, inp["grip"])


__all__ = ["OperatorInputs"]

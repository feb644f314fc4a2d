"""What a ``TeleopSession`` publishes: the immutable ``TeleopSnapshot`` with one ``ArmView`` per arm, and the
``SaveResult`` of a Save."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from backend.runtime.snapshot import Snapshot
from sim.constants import ARMS


@dataclass(frozen=True)
class ArmView:
    """One arm as the UI shows it. Poses are world frame [m]; rotations 3×3."""

    target_pos: np.ndarray
    target_rot: np.ndarray
    gripper_pos: np.ndarray
    gripper_rot: np.ndarray
    grip: float  # command 0 (closed) .. 1 (open)
    clamped: bool
    distance: float  # [m] from the measured gripper to the target


@dataclass(frozen=True)
class SaveResult:
    episode_id: str
    n_frames: int
    n_demos: int  # micro-demos added to the library
    library_demos: int | None  # library total after the add


@dataclass(frozen=True)
class TeleopSnapshot(Snapshot):
    """``Snapshot`` (scene, cameras, subtask progress) plus the teleop state.

    Args:
        engaged: the env ticks and follows the operator's targets.
        recording / frames / max_frames: a recording in progress and its length [ticks]; after Stop ``frames`` is
            the pending episode's length.
        arms: arm → ``ArmView``. ``episode_id`` (of ``Snapshot``) changes at every reset: targets jump back to the
            grippers then.
        proposal / proposal_id: the segmenter's spans of the pending (stopped, unsaved) recording; the id changes
            with every new proposal.
        saving: a Save is in flight. last_saved: the last Save's result.
        library_demos / library_episodes: the library's committed counts (None: not read yet / no library).
        message: the last notice for the operator (a refusal, an error, "saved …").
    """

    engaged: bool = False
    recording: bool = False
    frames: int = 0
    max_frames: int = 0
    arms: dict = field(default_factory=dict)
    proposal: tuple = ()
    proposal_id: int = 0
    saving: bool = False
    last_saved: SaveResult | None = None
    library_demos: int | None = None
    library_episodes: int | None = None
    message: str = ""

    @property
    def pending(self) -> bool:
        return bool(self.proposal)


def arm_views(env, ctl) -> dict[str, ArmView]:
    """arm → ``ArmView`` from the env and the ``sim.teleop.TeleopController`` ``ctl``."""
    arms = {}
    for arm in ARMS:
        st = ctl.status[arm]
        tp, tr = ctl.targets[arm]
        gp = env.state.gripper_pos(arm)
        arms[arm] = ArmView(tp.copy(), tr.copy(), gp, env.state.gripper_mat(arm), ctl.grip[arm], st.clamped,
                            float(np.linalg.norm(gp - tp)))
    return arms


__all__ = ["ArmView", "SaveResult", "TeleopSnapshot", "arm_views"]

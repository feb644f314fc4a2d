"""A goal localiser: the cameras + proprio + subtask instruction → where both grippers will be when the subtask ends.

Goal-warped replay (``goal_warp.py``, ``--replay-frame goal``) bends a library window's gripper path to end at the
query's subtask goal, so it is only as good as that goal's estimate. A policy's own goal tokens (``estimate_goal``)
placed it 2.9 cm off on SingleArmGrasp starts (results/goal_warp/), more than the 2.5 cm the reach allows. This model
is the image tower's hindsight-goal pretraining (``vision_pretrain.py``) kept as a product instead of thrown away,
with two changes for the job: its head also reads the proprio, and it regresses each gripper's goal *relative to
where that gripper is* — so an arm the subtask does not move is predicted to stay put instead of being localised
from pixels, and the warp's correction ``(gq - q0) - (gd - d0)`` is what is learned directly. It trains on the
policy_train partition (never the library, validation or evaluation) and is measured on validation windows.

    loc, report = train_localizer(train_cache, val_cache, LocalizerConfig())
    loc.save(dir); loc = GoalLocalizer.from_checkpoint(dir)
    goal = loc.estimate(observation)       # (2, 3) [m, robot base frame]: what ``NNReplayPolicy`` warps to

The checkpoint is a directory like the policy's (``checkpoint.py``): safetensors weights, config.json (tower config,
the subtask rows and target scaling, the weights' hash), provenance.json.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, replace

import numpy as np
import torch
import torch.nn as nn

from models.policy.configuration_policy import PolicyConfig
from models.policy.modeling_vision import ImageTower
from models.policy.vision_pretrain import GoalHead, GoalTargets, VisionPretrainConfig, fit_goal_head

FORMAT = "icivla-goal-localizer"


@dataclass
class LocalizerConfig:
    """Args:
    tower: the image tower's architecture (a ``PolicyConfig``: cameras, image sizes, CNN widths, keypoints; the
        policy's other fields are unused).
    train: steps, batch, learning rate and the episode-start oversampling of the hindsight-goal regression.
    goal_kind: which goal it regresses (``goal_warp.window_goals``): "keyframe" — each gripper where it is next
        commanded to close or open within the subtask, else where the subtask ends (a pick-and-place subtask's
        first goal is its cube, not its bin) — or "subtask" (the end only, as the policy's goal tokens).
    """

    tower: PolicyConfig = field(default_factory=PolicyConfig)
    train: VisionPretrainConfig = field(default_factory=lambda: VisionPretrainConfig(steps=3000, start_weight=8.0))
    goal_kind: str = "keyframe"

    def __post_init__(self):
        from models.policy.frame_names import GOAL_KINDS

        if self.goal_kind not in GOAL_KINDS:
            raise ValueError(f"goal_kind must be one of {GOAL_KINDS}, got {self.goal_kind!r}")
        if isinstance(self.tower, dict):
            self.tower = PolicyConfig.from_dict(self.tower)
        if isinstance(self.train, dict):
            self.train = VisionPretrainConfig(**self.train)


class GoalLocalizer(nn.Module):
    def __init__(self, cfg: LocalizerConfig, targets: GoalTargets, head: GoalHead | None = None,
                 tower: ImageTower | None = None):
        super().__init__()
        self.cfg, self.targets = cfg, targets
        self.tower = tower if tower is not None else ImageTower(cfg.tower)
        self.head = head if head is not None else GoalHead(
            len(self.tower.cameras) * cfg.tower.tokens_per_image, cfg.tower.n_embd, len(targets.subtasks),
            proprio_dim=cfg.tower.text.dims)
        self.eval()

    @torch.no_grad()
    def estimate(self, observation: Mapping) -> np.ndarray:
        """(2, 3) [m, robot base frame]: both grippers' goals in the observation's subtask — where each is next
        commanded to close or open, else where the subtask ends ("keyframe"), or the end only ("subtask")."""
        from models.policy.policy import query_window

        q = query_window(observation, self.cfg.tower)  # the policy's checks and image preparation
        images = {c: torch.from_numpy(q.images[c].transpose(2, 0, 1).copy())[None, None] for c in self.tower.cameras}
        proprio = q.proprio.reshape(1, -1)
        out = self.head(self.tower(images), torch.from_numpy(self.targets.ids([q.subtask_instruction])),
                        torch.from_numpy(proprio.astype(np.float32)))
        return self.targets.decode(out.numpy(), proprio)[0]

    @property
    def goal_kind(self) -> str:
        return self.cfg.goal_kind

    def knows(self, subtask_instruction: str) -> bool:
        """Whether this subtask had its own head row in training (others share the 'unseen' row)."""
        return str(subtask_instruction) in self.targets.subtasks

    # ------------------------------------------------------------------ files
    def save(self, path, prov: dict):
        from models.policy import checkpoint

        config = {"localizer": {"tower": self.cfg.tower.to_dict(), "train": asdict(self.cfg.train),
                                "goal_kind": self.cfg.goal_kind},
                  "targets": self.targets.to_dict()}
        return checkpoint.save(path, self, config, prov, fmt=FORMAT)

    @classmethod
    def from_checkpoint(cls, path) -> "GoalLocalizer":
        from models.policy import checkpoint

        meta = checkpoint.read_config(path, fmt=FORMAT)
        try:
            cfg = LocalizerConfig(**meta["localizer"])
            targets = GoalTargets.from_dict(meta["targets"])
        except (KeyError, TypeError, ValueError) as e:
            raise checkpoint.CheckpointError(f"{path}/config.json: not a goal localiser config ({e})") from None
        loc = cls(cfg, targets)
        checkpoint.load_weights(path, loc, meta)
        return loc.eval()


def relabel(cache, kind: str):
    """``cache`` with its goal column as ``kind`` goals (None stays None; "subtask" is the column as built)."""
    if cache is None or kind == "subtask" or cache.goal is None:
        return cache
    from models.policy.goal_warp import keyframe_goals

    return replace(cache, goal=keyframe_goals(cache, np.asarray(cache.goal, np.float64)).astype(np.float32))


def train_localizer(train_cache, val_cache, cfg: LocalizerConfig, progress: bool = True,
                    init: GoalLocalizer | None = None) -> tuple[GoalLocalizer, dict]:
    """Fit a localiser on ``train_cache``'s hindsight goals (a ``WindowCache`` with a goal column, the subtasks'
    ends; with ``cfg.goal_kind`` "keyframe" relabelled by ``keyframe_goals``); ``val_cache`` (optional) is what the
    report's errors are measured on, labelled the same way. Either may be a list of caches (several generated
    dirs): each is relabelled on its own — episode ids repeat across dirs — and then joined. ``init``: go on from
    this localiser's weights."""
    from models.policy.data import WindowCache

    def labelled(c):
        if c is None or not isinstance(c, (list, tuple)):
            return relabel(c, cfg.goal_kind)
        parts = [relabel(x, cfg.goal_kind) for x in c]
        return parts[0] if len(parts) == 1 else WindowCache.concat(parts)

    train_cache, val_cache = labelled(train_cache), labelled(val_cache)
    torch.manual_seed(cfg.train.seed)
    tower = init.tower if init is not None else ImageTower(cfg.tower)
    report, head, targets = fit_goal_head(tower, train_cache, val_cache, cfg.train, relative=True, use_proprio=True,
                                          progress=progress, head=None if init is None else init.head,
                                          targets=None if init is None else init.targets)
    if head is None:
        raise ValueError("a localiser needs at least one training step")
    return GoalLocalizer(cfg, targets, head, tower).eval(), report


__all__ = ["FORMAT", "GoalLocalizer", "LocalizerConfig", "relabel", "train_localizer"]

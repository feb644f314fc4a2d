"""Pretrain the policy's image tower on where the grippers are headed: a spatial pretext task from the demos themselves.

The paper's policy starts from Qwen3-VL, whose vision tower arrives pretrained; ours starts from random weights. Learned
through the action loss alone, it placed a 4 cm cube only to ~5 cm before the wrist camera saw it
(results/policy_experiments.md), and the closed loop failed by not steering sideways. So before the policy's own
training, the tower (every camera of a window together) and a throw-away head regress each window's **hindsight
goal**: both grippers' positions at the end of the window's subtask (the ``goal`` column of a ``WindowCache``), which
the episode's own proprio gives by forward kinematics — a label every recorded demonstration carries, no simulator
state. The head reads the tower's visual tokens and the subtask instruction (which goal is meant), never the proprio,
so the only way to the answer is through the images. The head is discarded afterwards: the policy still writes its
actions as text with its ordinary next-token head.

    cfg = VisionPretrainConfig(steps=1500)
    report = pretrain_tower(policy.model.tower, train_cache, val_cache, cfg)   # {"val_goal_error_cm": ..., ...}
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass

import numpy as np
import torch
import torch.nn as nn

from models.policy.action_frame import gripper_positions
from models.policy.data import WindowCache
from models.policy.modeling_vision import ImageTower


@dataclass
class VisionPretrainConfig:
    """Args:
    steps: optimisation steps (0: no pretraining). Each reads ``batch_size`` windows' images (every camera).
    batch_size, lr, weight_decay, warmup: AdamW with linear warm-up and cosine decay to 10% of ``lr``.
    eval_every: validation cadence [steps] (the goal error on the validation cache, if one is given).
    seed: parameters of the head and the batch stream.
    start_weight: episode-start windows (first subtask, phase < ``start_phase``) are drawn this many times as often as
        the others. They are the hard case: the gripper has not moved, the wrist cameras see the cube small or not
        at all, and the goal is only in the overhead view (1.0: uniform sampling).
    start_phase: the phase below which a first-subtask window counts as an episode start (also for the report).
    """

    steps: int = 1500
    batch_size: int = 64
    lr: float = 2e-3
    weight_decay: float = 0.01
    warmup: int = 50
    eval_every: int = 500
    seed: int = 0
    start_weight: float = 1.0
    start_phase: float = 0.05

    def __post_init__(self):
        if self.steps < 0 or self.batch_size < 1 or self.eval_every < 1:
            raise ValueError("steps must be >= 0, batch_size and eval_every >= 1")
        if self.start_weight <= 0 or not 0 < self.start_phase <= 1:
            raise ValueError(f"start_weight must be > 0 and start_phase in (0, 1], got {self.start_weight}, "
                             f"{self.start_phase}")
        if self.lr <= 0:
            raise ValueError(f"lr must be > 0, got {self.lr}")


class GoalHead(nn.Module):
    """Visual tokens (B, T, C) + a subtask id [+ the proprio (B, 14)] → both grippers' normalised goal (B, 6).
    Throw-away in policy pretraining; kept by the goal localiser (``goal_localizer.py``), which also reads the proprio
    (``proprio_dim`` > 0) and regresses the goal relative to where the grippers are."""

    def __init__(self, n_tokens: int, n_embd: int, n_subtasks: int, hidden: int = 256, proprio_dim: int = 0):
        super().__init__()
        self.subtask = nn.Embedding(n_subtasks + 1, n_tokens * n_embd)  # last row: a subtask not seen in training
        self.proprio = nn.Linear(proprio_dim, n_tokens * n_embd) if proprio_dim else None
        self.mlp = nn.Sequential(nn.GELU(), nn.Linear(n_tokens * n_embd, hidden), nn.GELU(), nn.Linear(hidden, 6))

    def forward(self, tokens: torch.Tensor, subtask: torch.Tensor, proprio: torch.Tensor | None = None) -> torch.Tensor:
        x = tokens.flatten(1) + self.subtask(subtask)
        if self.proprio is not None:
            if proprio is None:
                raise ValueError("this goal head reads the proprio: pass it")
            x = x + self.proprio(proprio)
        return self.mlp(x)


def _regressed(goals, proprio, relative: bool) -> np.ndarray:
    """(N, 6) what a goal head regresses before scaling: the goals [m], or minus the grippers' positions."""
    g = np.asarray(goals, np.float64).reshape(-1, 2, 3)
    if relative:
        g = g - gripper_positions(np.asarray(proprio, np.float64))
    return g.reshape(-1, 6)


@dataclass
class GoalTargets:
    """How a goal head's outputs map to goals [m]: ``goal = out * std + mean (+ the grippers' current positions if
    relative)``, per window (2, 3) per arm, and which subtask instruction is which head row."""

    subtasks: list[str]
    mean: np.ndarray  # (6,)
    std: np.ndarray  # (6,)
    relative: bool = False

    def ids(self, instructions) -> np.ndarray:
        index = {n: i for i, n in enumerate(self.subtasks)}
        return np.array([index.get(str(s), len(self.subtasks)) for s in instructions], np.int64)

    def encode(self, goals: np.ndarray, proprio: np.ndarray) -> np.ndarray:
        """(N, 2, 3) goals [m] → (N, 6) normalised targets."""
        return ((_regressed(goals, proprio, self.relative) - self.mean) / self.std).astype(np.float32)

    def decode(self, out: np.ndarray, proprio: np.ndarray) -> np.ndarray:
        """(N, 6) head outputs → (N, 2, 3) goals [m] in the robot base frame."""
        g = (np.asarray(out, np.float64) * self.std + self.mean).reshape(-1, 2, 3)
        return g + gripper_positions(np.asarray(proprio, np.float64)) if self.relative else g

    @classmethod
    def fit(cls, goals: np.ndarray, proprio: np.ndarray, subtasks, relative: bool) -> "GoalTargets":
        g = _regressed(goals, proprio, relative)
        return cls(sorted(set(map(str, subtasks))), g.mean(0), g.std(0) + 1e-3, relative)

    def to_dict(self) -> dict:
        return {"subtasks": list(self.subtasks), "mean": self.mean.tolist(), "std": self.std.tolist(),
                "relative": self.relative}

    @classmethod
    def from_dict(cls, d: dict) -> "GoalTargets":
        return cls(list(d["subtasks"]), np.asarray(d["mean"], np.float64), np.asarray(d["std"], np.float64),
                   bool(d["relative"]))


def _goal_rows(cache: WindowCache) -> np.ndarray:
    if cache.goal is None:
        raise ValueError("vision pretraining needs a window cache with goals (built from episodes)")
    return np.where(np.isfinite(np.asarray(cache.goal)).reshape(len(cache), -1).all(1))[0]


def start_windows(cache: WindowCache, rows: np.ndarray, start_phase: float) -> np.ndarray:
    """(len(rows),) bool: the rows that are episode starts (first subtask, phase < ``start_phase``)."""
    return (np.asarray(cache.subtask_index)[rows] == 0) & (np.asarray(cache.phase)[rows] < start_phase)


def _images(tower: ImageTower, cache: WindowCache, idx: np.ndarray) -> dict[str, torch.Tensor]:
    # (B, 1, 3, H, W): one window per sample, the layout the tower reads in prompts
    return {cam: torch.from_numpy(np.ascontiguousarray(cache.images[cam][idx])).permute(0, 3, 1, 2).unsqueeze(1)
            for cam in tower.cameras}


def _lr(step: int, cfg: VisionPretrainConfig) -> float:
    if step < cfg.warmup:
        return cfg.lr * (step + 1) / cfg.warmup
    t = (step - cfg.warmup) / max(1, cfg.steps - cfg.warmup)
    return cfg.lr * (0.1 + 0.9 * 0.5 * (1 + np.cos(np.pi * min(t, 1.0))))


@torch.no_grad()
def predict_goals(tower: ImageTower, head: GoalHead, cache: WindowCache, rows: np.ndarray, targets: GoalTargets,
                  batch: int = 128) -> np.ndarray:
    """(len(rows), 2, 3) [m] the head's goals for these windows of ``cache``."""
    was = tower.training
    tower.eval(), head.eval()
    pred = []
    for i in range(0, len(rows), batch):
        r = rows[i:i + batch]
        proprio = np.asarray(cache.proprio)[r]
        out = head(tower(_images(tower, cache, r)), torch.from_numpy(targets.ids([cache.subtask_instruction[j]
                                                                                   for j in r])),
                   torch.from_numpy(proprio.astype(np.float32)) if head.proprio is not None else None)
        pred.append(targets.decode(out.numpy(), proprio))
    tower.train(was), head.train(was)
    return np.concatenate(pred) if pred else np.zeros((0, 2, 3))


def goal_errors(tower: ImageTower, head: GoalHead, cache: WindowCache, rows: np.ndarray, targets: GoalTargets,
                batch: int = 128) -> np.ndarray:
    """(len(rows),) per window: the larger of the two grippers' goal errors [m]."""
    true = np.asarray(cache.goal)[rows].reshape(len(rows), 2, 3)
    return np.linalg.norm(predict_goals(tower, head, cache, rows, targets, batch) - true, axis=-1).max(-1)


def pretrain_tower(tower: ImageTower, train: WindowCache, val: WindowCache | None, cfg: VisionPretrainConfig,
                   progress: bool = True) -> dict:
    """Train ``tower`` in place on the hindsight-goal regression; returns what it measured (JSON-able)."""
    return fit_goal_head(tower, train, val, cfg, progress=progress)[0]


def fit_goal_head(tower: ImageTower, train: WindowCache, val: WindowCache | None, cfg: VisionPretrainConfig,
                  relative: bool = False, use_proprio: bool = False, progress: bool = True, head: GoalHead | None = None,
                  targets: GoalTargets | None = None):
    """Train ``tower`` and a goal head in place on the hindsight-goal regression → (report, head, targets).
    ``relative``: regress each gripper's goal minus its current position; ``use_proprio``: the head reads the proprio
    too (the goal localiser; policy pretraining uses neither, so that only the images lead to the answer).
    ``head`` / ``targets``: go on training these (a resumed or fine-tuned localiser) instead of new ones."""
    from tqdm import tqdm

    if cfg.steps == 0:
        return {"steps": 0}, head, targets
    rows = _goal_rows(train)
    if not len(rows):
        raise ValueError("the training cache has no window with a finite goal")
    proprio = np.asarray(train.proprio)[rows]
    goals = np.asarray(train.goal)[rows]
    if targets is None:
        targets = GoalTargets.fit(goals, proprio, [train.subtask_instruction[i] for i in rows], relative)
    target = targets.encode(goals, proprio)
    train_ids = targets.ids([train.subtask_instruction[i] for i in rows])
    if head is None:
        with torch.random.fork_rng():  # a seeded head that leaves the caller's RNG stream alone
            torch.manual_seed(cfg.seed)
            head = GoalHead(len(tower.cameras) * tower.encoders[tower.cameras[0]].tokens, tower.camera_emb.shape[1],
                            len(targets.subtasks), proprio_dim=proprio.shape[1] if use_proprio else 0)
    proprio_t = torch.from_numpy(proprio.astype(np.float32))
    params = list(tower.parameters()) + list(head.parameters())
    opt = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
    val_rows = _goal_rows(val) if val is not None else np.zeros(0, np.int64)
    rng = np.random.default_rng([cfg.seed, 7])
    p = np.where(start_windows(train, rows, cfg.start_phase), cfg.start_weight, 1.0)
    p = p / p.sum()
    val_start = start_windows(val, val_rows, cfg.start_phase) if len(val_rows) else np.zeros(0, bool)
    history, t0 = [], time.perf_counter()
    tower.train(), head.train()
    bar = tqdm(range(cfg.steps), desc="vision pretrain", unit="step", disable=not progress)
    for step in bar:
        for grp in opt.param_groups:
            grp["lr"] = _lr(step, cfg)
        b = rng.integers(0, len(rows), cfg.batch_size) if cfg.start_weight == 1.0 else \
            rng.choice(len(rows), cfg.batch_size, p=p)
        out = head(tower(_images(tower, train, rows[b])), torch.from_numpy(train_ids[b]),
                   proprio_t[b] if head.proprio is not None else None)
        loss = ((out - torch.from_numpy(target[b])) ** 2).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        opt.step()
        bar.set_postfix(loss=f"{loss.item():.3f}")
        done = step + 1
        if len(val_rows) and (done % cfg.eval_every == 0 or done == cfg.steps):
            e = goal_errors(tower, head, val, val_rows, targets)
            point = {"step": done, "train_loss": loss.item(), "val_goal_error_cm": float(np.median(e) * 100)}
            if val_start.any():
                point["val_start_goal_error_cm"] = float(np.median(e[val_start]) * 100)
            history.append(point)
            bar.write(f"vision pretrain step {done}: median goal error on validation "
                      f"{point['val_goal_error_cm']:.2f} cm"
                      + (f", episode starts {point['val_start_goal_error_cm']:.2f} cm" if val_start.any() else ""))
    report = {"config": asdict(cfg), "steps": cfg.steps, "wall_s": time.perf_counter() - t0,
              "n_windows": int(len(rows)), "final_train_loss": loss.item(), "history": history}
    if len(val_rows):
        mean = np.asarray(goals, np.float64).reshape(-1, 2, 3).mean(0)  # guessing the training windows' mean goal
        baseline = np.linalg.norm((np.asarray(val.goal)[val_rows].reshape(-1, 2, 3) - mean), axis=-1).max(-1)
        report |= {"val_goal_error_cm": history[-1]["val_goal_error_cm"],
                   "val_mean_goal_error_cm": float(np.median(baseline) * 100)}
        if val_start.any():
            report |= {"val_start_goal_error_cm": history[-1]["val_start_goal_error_cm"],
                       "val_start_mean_goal_error_cm": float(np.median(baseline[val_start]) * 100),
                       "n_val_start": int(val_start.sum())}
    return report, head, targets


__all__ = ["GoalHead", "GoalTargets", "VisionPretrainConfig", "fit_goal_head", "goal_errors", "predict_goals",
           "pretrain_tower", "start_windows"]

"""Nearest-neighbour replay (VINN-style, no learning): find the library window closest to the current observation
and execute its recorded chunk. The baseline that shows what a learned policy adds over copying the library.

    cfg = NNReplayConfig()
    pool = WindowCache.from_demos(library.demos(partition="library"), cfg.window_config())   # at cfg's sizes
    policy = NNReplayPolicy(pool, stats, cfg)          # the TextActionPolicy contract: reset() / infer(obs, demos)
    out = policy.infer(observation)                    # actions (k, 14), demo_id, distance, neighbours

Distance (from observable inputs only, among the windows of the query's subtask — ``InstructionIndex``, from the
instructions; the subtask comes from the rollout's tracker): ``ObservationDistance``, ``w_overhead · mse(overhead
pixels) + w_wrist · mse(wrist pixels) + w_proprio · mse(proprio)``, pixels in [0, 1] at ``image_sizes``, proprio
min–max normalised with the library's statistics. With
``neighbours`` > 1 the chunks of the nearest windows are averaged with weights softmax(−d / temperature) (VINN).
It takes no retrieved context (``uses_context = False``) and has no confidence (None).

``frame`` says how a neighbour's chunk is carried over to the query (``models.policy.action_frame``): "absolute"
replays its joint targets as recorded (the arm goes where the demo's arm went); "relative" adds the demo's joint
motion to the query's joints; "ee" applies the demo's gripper motion (offset and rotation from the demo's own
gripper pose) to the query's gripper pose, solved by IK — the question in-context imitation asks of a frame: does a
demonstration's motion transfer to a scene that is not exactly its own? "goal" warps the neighbour's gripper path
to end at the query's subtask goal, which a goal estimator (a policy with goal tokens: ``estimate_goal``) reads
from the cameras (``models.policy.goal_warp``). "in-hand" carries each arm over as recorded ("absolute") while its
gripper is open and as gripper motion ("ee") once it has been commanded closed: before the grasp the demo's arm
goes where *its* object was, which a dense library puts near the query's; once the object is in the hand it moves
with the hand, so the demo's motion from its own grip is what transfers — a lift goes straight up from wherever
the query's gripper closed, instead of dragging the object to where the demo's was.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from models.normalization import NormStats
from models.policy.instruction_match import InstructionIndex
from models.policy.frame_names import REPLAY_FRAMES
from models.policy.observation_distance import ObservationDistance, ObservationDistanceConfig



@dataclass
class NNReplayConfig:
    """Args:
    distance: what "nearest" means (``ObservationDistanceConfig``: cameras, the sizes their pixels are compared
        at, the weights of pixels and proprio).
    neighbours: windows averaged (1: replay the single nearest window's chunk as recorded).
    temperature: softmax temperature of the distances when averaging.
    chunk_len: steps of the window's chunk executed (None: all the library's k).
    chunk_rate: control steps between the library chunks' labels (the library's ``TextActionConfig.chunk_rate``).
    frame: "absolute" | "relative" | "ee" | "goal" | "in-hand" — how a neighbour's chunk is carried over to the
        query (module docstring); "goal" needs a goal estimator.
    share_subtasks: candidates with the query's exact subtask instruction from every task, not only the query's
        (``InstructionIndex``).
    min_shift: frame "goal": [m] an arm whose warp correction is smaller is replayed as recorded
        (``goal_warp.warp_chunk``; 0: every arm is warped).
    goal_kind: frame "goal": what a library window's goal is, which must be what the estimator estimates —
        "subtask" (where the subtask ends: a policy's goal tokens) or "keyframe" (the next gripper event, else the
        subtask's end: a goal localiser trained so; ``goal_warp.keyframe_goals``).
    """

    distance: ObservationDistanceConfig = field(default_factory=ObservationDistanceConfig)
    neighbours: int = 1
    temperature: float = 0.01
    chunk_len: int | None = None
    chunk_rate: int = 5
    frame: str = "absolute"
    share_subtasks: bool = True
    goal_kind: str = "subtask"
    min_shift: float = 0.0

    def __post_init__(self):
        from models.policy.frame_names import GOAL_KINDS

        if self.goal_kind not in GOAL_KINDS:
            raise ValueError(f"goal_kind must be one of {GOAL_KINDS}, got {self.goal_kind!r}")
        if self.frame not in REPLAY_FRAMES:
            raise ValueError(f"frame must be one of {REPLAY_FRAMES}, got {self.frame!r}")
        if isinstance(self.distance, dict):
            self.distance = ObservationDistanceConfig(**self.distance)
        if self.min_shift < 0:
            raise ValueError(f"min_shift must be >= 0, got {self.min_shift}")
        if self.neighbours < 1 or self.temperature <= 0 or self.chunk_rate < 1:
            raise ValueError("neighbours and chunk_rate must be >= 1 and temperature > 0")
        if self.chunk_len is not None and self.chunk_len < 1:
            raise ValueError(f"chunk_len must be >= 1 (or None), got {self.chunk_len}")

    @property
    def cameras(self) -> tuple[str, ...]:
        return self.distance.cameras

    @property
    def image_sizes(self) -> dict[str, tuple[int, int]]:
        return self.distance.image_sizes

    def window_config(self):
        """The ``PolicyConfig`` a ``WindowCache`` of this baseline's pool is cut with (only cameras, image sizes and
        the chunk length matter)."""
        from models.policy.configuration_policy import PolicyConfig
        from models.text_actions import TextActionConfig

        return PolicyConfig(cameras=self.cameras, image_sizes=dict(self.image_sizes),
                            text=TextActionConfig(chunk_len=self.chunk_len or 1, chunk_rate=self.chunk_rate))

    def to_dict(self) -> dict:
        return asdict(self) | {"distance": self.distance.to_dict()}


class NNReplayPolicy:
    name = "nn-replay"
    uses_context = False

    def __init__(self, pool, stats: NormStats, cfg: NNReplayConfig | None = None, goal_estimator=None):
        self.cfg = cfg or NNReplayConfig()
        if self.cfg.frame == "goal" and goal_estimator is None:
            raise ValueError('nn-replay with frame "goal" needs a goal estimator (observation -> (2, 3) [m])')
        self.goal_estimator = goal_estimator
        self.pool, self.stats = pool, stats
        for cam in self.cfg.cameras:
            if cam not in pool.images:
                raise ValueError(f"the pool has no {cam!r} images (has {sorted(pool.images)})")
            h, w = pool.images[cam].shape[1:3]
            if (w, h) != self.cfg.image_sizes[cam]:
                raise ValueError(f"the pool's {cam!r} images are {w}x{h}; nn-replay compares at "
                                 f"{self.cfg.image_sizes[cam]}: cut the pool with cfg.window_config()")
        if self.cfg.chunk_len is not None and pool.actions.shape[1] < self.cfg.chunk_len:
            raise ValueError(f"the pool's chunks have {pool.actions.shape[1]} steps, chunk_len is {self.cfg.chunk_len}")
        self.chunk_rate = self.cfg.chunk_rate
        self.index = InstructionIndex(pool.task, pool.global_instruction, pool.subtask_instruction,
                                      self.cfg.share_subtasks)
        self.distance = ObservationDistance(pool, stats.proprio, self.cfg.distance)
        if self.cfg.frame == "goal":
            from models.policy.goal_warp import window_goals

            self.goals = window_goals(pool, self.cfg.goal_kind)

    def reset(self) -> None:
        """Nothing to reset: every chunk is a fresh look-up."""

    def distances(self, observation, idx: np.ndarray) -> np.ndarray:
        """(len(idx),) ``ObservationDistance`` of pool windows ``idx`` to ``observation``."""
        return self.distance(observation["images"], observation["proprio"], idx)

    def infer(self, observation, demos=()) -> dict:
        missing = [k for k in ("images", "proprio", "instruction", "subtask_instruction") if k not in observation]
        if missing:
            raise ValueError(f"observation lacks {missing}")
        absent = [c for c in self.cfg.cameras if c not in observation["images"]]
        if absent:
            raise ValueError(f"observation images lack cameras {absent}")
        key = (str(observation["instruction"]), str(observation["subtask_instruction"]))
        idx = self.index.candidates(*key)
        d = self.distances(observation, idx)
        k = self.cfg.chunk_len or self.pool.actions.shape[1]
        order = np.argsort(d, kind="stable")[: self.cfg.neighbours]
        chunks = np.asarray(self.pool.actions[idx[order]][:, :k], np.float64)  # (n, k, 14) as recorded
        frame = self.cfg.frame
        goal = None
        if frame == "goal":
            from models.policy.goal_warp import warp_chunk

            goal = np.asarray(self.goal_estimator(observation), np.float64).reshape(2, 3)
            q = np.asarray(observation["proprio"], np.float64)
            chunks = np.stack([warp_chunk(c, self.pool.proprio[idx[o]], self.goals[idx[o]], q, goal,
                                          min_shift=self.cfg.min_shift)
                               for c, o in zip(chunks, order)]).astype(np.float64)
        elif frame == "in-hand":
            chunks = np.stack([in_hand(c, self.pool.proprio[idx[o]], observation) for c, o in zip(chunks, order)])
        model_frame = frame in ("relative", "ee")  # averaged as motions, then applied from the query's start
        if model_frame:
            from models.policy.action_frame import to_model, to_robot

            chunks = to_model(chunks, np.asarray(self.pool.proprio[idx[order]], np.float64), frame)
        w = np.exp(-(d[order] - d[order[0]]) / self.cfg.temperature)
        actions = np.tensordot(w / w.sum(), chunks, 1)
        if model_frame:
            actions = to_robot(actions, np.asarray(observation["proprio"], np.float64), frame)
        actions = np.asarray(actions, np.float32)
        best = int(idx[order[0]])
        return {"actions": actions, "text": "", "confidence": None, "confidence_min": None,
                "demo_id": self.pool.demo_id[best], "distance": float(d[order[0]]), "n_context": 0,
                "neighbours": [self.pool.demo_id[int(idx[o])] for o in order],
                "neighbour_distances": [float(d[o]) for o in order]} | ({} if goal is None else {"goal": goal})


def closed_arms(observation) -> list[str]:
    """The arms whose gripper was last commanded closed (below 0.5; without a last action: measured below 0.5)."""
    from sim.constants import ARMS, GRIPPER_DIM

    last = observation.get("last_action")
    src = np.asarray(observation["proprio"] if last is None else last, np.float64)
    return [arm for arm in ARMS if src[GRIPPER_DIM[arm]] < 0.5]


def in_hand(chunk, demo_proprio, observation) -> np.ndarray:
    """One neighbour's (k, 14) chunk carried over in the "in-hand" frame (module docstring)."""
    from models.policy.action_frame import to_model, to_robot
    from sim.constants import ARM_OFFSET

    out = np.array(chunk, np.float64)
    arms = closed_arms(observation)
    if arms:
        q = np.asarray(observation["proprio"], np.float64)
        moved = to_robot(to_model(out, np.asarray(demo_proprio, np.float64), "ee"), q, "ee")
        for arm in arms:
            off = ARM_OFFSET[arm]
            out[:, off:off + 7] = moved[:, off:off + 7]
    return out


__all__ = ["NNReplayConfig", "NNReplayPolicy", "closed_arms", "in_hand"]

"""Tiny procedurally drawn episodes for the retriever tests: a reach-then-lift task where the right motion depends on
where the cube is, which only the images (and, as the gripper moves, the proprio) show.

Each episode has a cube at a random table position; the left gripper starts at a random pose, reaches above the
cube (``reach_cube``), then lifts (``lift_cube``). The overhead image draws the cube and the gripper as coloured
squares at their positions; the wrist images shade with the gripper-to-cube distance; proprio carries the gripper
position. Real ``EpisodeData`` → real ``MicroDemoBuilder`` → real micro-demos (and a real Library where a test
adds them), so everything downstream runs as on recorded episodes — in milliseconds instead of ~10 s an episode.
"""

from __future__ import annotations

import numpy as np

from backend.library.microdemo import MicroDemoBuilder, MicroDemoConfig
from backend.library.schema import EpisodeData, SubtaskSpan
from models.normalization import NormStats, WorkspaceBounds
from models.text_actions import TextActionConfig

T = 60
TASK, INSTRUCTION = "ToyReachLift", "pick up the cube"
LOW, HIGH = np.array([-0.3, -0.3, 0.0]), np.array([0.3, 0.3, 0.4])


def _px(p, w, h):
    u = (p[:2] - LOW[:2]) / (HIGH[:2] - LOW[:2])
    return int(np.clip(u[0] * (w - 1), 0, w - 1)), int(np.clip((1 - u[1]) * (h - 1), 0, h - 1))


def _square(img, c, r, color):
    x, y = c
    img[max(0, y - r):y + r + 1, max(0, x - r):x + r + 1] = color


def synthetic_episode(seed: int, partition: str) -> EpisodeData:
    rng = np.random.default_rng(seed)
    cube = np.array([rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2), 0.02])
    start = np.array([rng.uniform(-0.25, 0.25), rng.uniform(-0.25, 0.25), 0.25])
    above = cube + [0, 0, 0.05]
    lifted = cube + [0, 0, 0.3]
    t = np.linspace(0, 1, T // 2)[:, None]
    left = np.concatenate([start + (above - start) * t, above + (lifted - above) * t])  # (T, 3)
    right = np.tile([0.25, -0.25, 0.25], (T, 1))
    gripper = np.stack([left, right], 1).astype(np.float32)  # (T, 2, 3)
    proprio = np.zeros((T, 14), np.float32)
    proprio[:, :3] = left
    proprio[:, 6] = np.r_[np.ones(T // 2), np.zeros(T - T // 2)]  # open while reaching, closed while lifting
    proprio[:, 7:10] = right
    actions = np.roll(proprio, -5, axis=0)
    actions[-5:] = proprio[-1]
    over = np.full((T, 120, 160, 3), 90, np.uint8)
    wl = np.zeros((T, 72, 96, 3), np.uint8)
    wr = np.full((T, 72, 96, 3), 60, np.uint8)
    for i in range(T):
        _square(over[i], _px(cube, 160, 120), 4, (220, 30, 30))
        _square(over[i], _px(left[i], 160, 120), 3, (30, 30, 220))
        d = np.linalg.norm(left[i] - cube)
        wl[i] = int(np.clip(255 * (1 - d / 0.5), 0, 255))
    spans = [SubtaskSpan("reach_cube", "move the left gripper above the cube", 0, T // 2),
             SubtaskSpan("lift_cube", "lift the cube", T // 2, T)]
    return EpisodeData(f"{TASK}-{partition}-{seed:04d}", TASK, "expert", partition, INSTRUCTION, spans, actions,
                       proprio, gripper, {"overhead": over, "wrist_left": wl, "wrist_right": wr}, seed=seed)


def toy_builder() -> MicroDemoBuilder:
    stats = NormStats.fit([np.tile(LOW.tolist() * 4 + [0, 0], (2, 1))[:, :14],
                           np.tile(HIGH.tolist() * 4 + [1, 1], (2, 1))[:, :14]], [np.zeros((1, 14)), np.ones((1, 14))])
    return MicroDemoBuilder(MicroDemoConfig(stride=5, text=TextActionConfig(chunk_len=8, chunk_rate=2)), stats,
                            WorkspaceBounds(LOW, HIGH))


def toy_demos(seeds, partition: str, builder: MicroDemoBuilder | None = None) -> list:
    builder = builder or toy_builder()
    return [d for s in seeds for d in builder.from_episode(synthetic_episode(s, partition))]

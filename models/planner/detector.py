"""``CompletionDetector``: the completion network with what it needs around it — image resizing, proprio
normalisation (the training rows' mean and std) and the subtask instruction's text code.

    det = CompletionDetector.create(DetectorConfig(), proprio_mean, proprio_std)
    p = det.probability(observation, "grasp the red cube with the left gripper")   # observation: images + proprio
    ps = det.probabilities(images, proprio, instructions)                         # batched, (N,) in [0, 1]

It reads camera images and proprioception only: never object poses, contacts or the env's subtask progress.
"""

from __future__ import annotations

import numpy as np
import torch

from models.planner.configuration_detector import PROPRIO_DIM, DetectorConfig
from models.planner.modeling_detector import CompletionNet
from models.retriever.text_encoder import MINILM_DIM, word_ids

MAX_WORDS = 16


def resize_images(frames: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(N, H, W, 3) uint8 → (N, h, w, 3) at ``size`` = (w, h), area filter (as the training cache resizes)."""
    w, h = size
    if frames.shape[1:3] == (h, w):
        return frames
    import cv2

    return np.stack([cv2.resize(np.ascontiguousarray(f), (w, h), interpolation=cv2.INTER_AREA) for f in frames])


class CompletionDetector:
    def __init__(self, net: CompletionNet, proprio_mean: np.ndarray, proprio_std: np.ndarray):
        self.net, self.config = net, net.config
        self.proprio_mean = np.asarray(proprio_mean, np.float32).reshape(PROPRIO_DIM)
        self.proprio_std = np.maximum(np.asarray(proprio_std, np.float32).reshape(PROPRIO_DIM), 1e-3)
        self._text: dict[str, tuple[np.ndarray, np.ndarray]] = {}

    @classmethod
    def create(cls, config: DetectorConfig, proprio_mean, proprio_std) -> "CompletionDetector":
        torch.manual_seed(config.seed)
        return cls(CompletionNet(config), proprio_mean, proprio_std)

    # ------------------------------------------------------------------ inputs
    def image_tensors(self, images: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
        """camera → (N, H, W, 3) uint8 at any size → camera → (N, 3, h, w) float in [0, 1]."""
        missing = [c for c in self.config.cameras if c not in images]
        if missing:
            raise ValueError(f"the completion detector needs cameras {list(self.config.cameras)}; missing {missing}")
        return {c: torch.from_numpy(resize_images(np.asarray(images[c]), self.config.image_sizes[c]))
                .permute(0, 3, 1, 2).float().div_(255.0) for c in self.config.cameras}

    def proprio_tensor(self, proprio: np.ndarray) -> torch.Tensor:
        p = np.asarray(proprio, np.float32).reshape(-1, PROPRIO_DIM)
        return torch.from_numpy((p - self.proprio_mean) / self.proprio_std)

    def text_tensors(self, instructions: list[str]) -> tuple[torch.Tensor, torch.Tensor]:
        """(N, 384) MiniLM vectors (zeros for text_model "none") and (N, MAX_WORDS) hashed word ids."""
        new = sorted({s for s in instructions if s not in self._text})
        if new:
            if self.config.text_model == "minilm":
                from models.planner.text_match import text_vectors

                vecs = text_vectors(new)
            else:
                vecs = np.zeros((len(new), MINILM_DIM), np.float32)
            ids = word_ids(new, self.config.word_buckets, MAX_WORDS)
            self._text.update({s: (v, i) for s, v, i in zip(new, vecs, ids)})
        vec = np.stack([self._text[s][0] for s in instructions]).astype(np.float32)
        ids = np.stack([self._text[s][1] for s in instructions])
        return torch.from_numpy(vec), torch.from_numpy(ids)

    # ------------------------------------------------------------------ inference
    @torch.no_grad()
    def probabilities(self, images: dict[str, np.ndarray], proprio: np.ndarray, instructions: list[str],
                      batch_size: int = 256) -> np.ndarray:
        """(N,) p(complete) for N frames (images camera → (N, H, W, 3) uint8, proprio (N, 14)) and their
        current subtask instructions."""
        self.net.eval()
        n = len(instructions)
        out = []
        for s in range(0, n, batch_size):
            sl = slice(s, s + batch_size)
            vec, ids = self.text_tensors(list(instructions[sl]))
            logits, _ = self.net(self.image_tensors({c: v[sl] for c, v in images.items()}),
                                 self.proprio_tensor(np.asarray(proprio)[sl]), vec, ids)
            out.append(torch.sigmoid(logits).numpy())
        return np.concatenate(out) if out else np.zeros(0, np.float32)

    def probability(self, observation: dict, subtask_instruction: str) -> float:
        """p(complete) of one observation (``{"images": camera → (H, W, 3), "proprio": (14,)}``)."""
        images = {c: np.asarray(observation["images"][c])[None] for c in self.config.cameras
                  if c in observation["images"]}
        return float(self.probabilities(images, np.asarray(observation["proprio"])[None], [subtask_instruction])[0])


__all__ = ["CompletionDetector", "MAX_WORDS", "resize_images"]

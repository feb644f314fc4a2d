"""What the encoder reads, and nothing else: instructions, camera images at the window start, proprio.

    table = FeatureTable.from_demos(demos, config, text_cache)     # decoded once; JPEGs → small uint8 arrays
    inputs = table.inputs(np.arange(128))                          # RetrieverInputs of rows 0..127 (torch tensors)
    q = FeatureTable.from_query(global_instruction, subtask_instruction, images, proprio, config, text_cache)

``from_demos`` reads only ``global_instruction``, ``subtask_instruction``, ``images`` and ``proprio`` of each
micro-demo: never its actions, action text or waypoints (a test hands it demos whose action fields raise).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import torch

from models.retriever.configuration_retriever import PROPRIO_DIM, RetrieverConfig
from models.retriever.text_encoder import TextCache, word_ids

MAX_WORDS = 16


@dataclass
class RetrieverInputs:
    """A batch of encoder inputs.

    Args:
        text: (B, 2, 384) frozen MiniLM vectors of (global, subtask) instruction.
        words: (B, 2, MAX_WORDS) hashed word ids of the same two strings (padded with ``word_buckets``).
        images: camera → (B, 3, H, W) uint8.
        proprio: (B, 14) raw proprio (the model normalises it with the training split's statistics).
        image_features: (B, F) the cameras' CNN outputs, already computed by frozen CNNs (``images`` is then empty);
            None: the model runs its CNNs on ``images``.
    """

    text: torch.Tensor
    words: torch.Tensor
    images: dict[str, torch.Tensor]
    proprio: torch.Tensor
    image_features: torch.Tensor | None = None

    def __len__(self) -> int:
        return self.proprio.shape[0]


def decode_image(image, size: tuple[int, int], jpeg_quality: int = 0) -> np.ndarray:
    """JPEG bytes or an (H, W, 3) uint8 RGB array → (3, h, w) uint8 at ``size`` = (w, h).

    A raw array is first round-tripped through JPEG at ``jpeg_quality`` (0: not), so a live frame looks like the
    library's stored JPEGs."""
    if isinstance(image, (bytes, bytearray, memoryview)):
        img = cv2.imdecode(np.frombuffer(bytes(image), np.uint8), cv2.IMREAD_COLOR)
        if img is None:
            raise ValueError("image bytes are not a JPEG")
    else:
        arr = np.asarray(image)
        if arr.ndim != 3 or arr.shape[2] != 3 or arr.dtype != np.uint8:
            raise ValueError(f"image must be JPEG bytes or (H, W, 3) uint8 RGB, got {arr.dtype} {arr.shape}")
        img = cv2.cvtColor(np.ascontiguousarray(arr), cv2.COLOR_RGB2BGR)
        if jpeg_quality:
            ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
            img = cv2.imdecode(buf, cv2.IMREAD_COLOR)
    img = cv2.resize(img, tuple(size), interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(cv2.cvtColor(img, cv2.COLOR_BGR2RGB).transpose(2, 0, 1))


@dataclass
class FeatureTable:
    """Encoder inputs of N items as numpy arrays (rows gathered into batches by ``inputs``).

    Args:
        text: (U, 384) MiniLM vectors of the U unique instruction strings; text_index (N, 2) rows into it.
        words: (N, 2, MAX_WORDS); images: camera → (N, 3, H, W) uint8; proprio: (N, 14) float32.
        image_features: (N, F) cached outputs of frozen CNNs (``Embedder.with_image_features``), which ``inputs``
            then hands out instead of the images; None: none cached.
    """

    text: np.ndarray
    text_index: np.ndarray
    words: np.ndarray
    images: dict[str, np.ndarray]
    proprio: np.ndarray
    image_features: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.proprio)

    @classmethod
    def build(cls, instructions: list[tuple[str, str]], images: list[dict], proprio: np.ndarray,
              config: RetrieverConfig, cache: TextCache, jpeg_quality: int = 0) -> "FeatureTable":
        n = len(instructions)
        proprio = np.asarray(proprio, np.float32).reshape(n, -1)
        if proprio.shape[1] != PROPRIO_DIM:
            raise ValueError(f"proprio must have {PROPRIO_DIM} values, got {proprio.shape[1]}")
        if not np.isfinite(proprio).all():
            raise ValueError("proprio has non-finite values")
        strings = sorted({s for pair in instructions for s in pair})
        where = {s: i for i, s in enumerate(strings)}
        text_index = np.array([[where[g], where[s]] for g, s in instructions], np.int64).reshape(n, 2)
        flat = [s for pair in instructions for s in pair]
        words = word_ids(flat, config.word_buckets, MAX_WORDS).reshape(n, 2, MAX_WORDS)
        ims = {}
        for cam in config.cameras:
            w, h = config.image_sizes[cam]
            arr = np.zeros((n, 3, h, w), np.uint8)  # a camera an item lacks stays black
            for i, d in enumerate(images):
                if cam in d:
                    arr[i] = decode_image(d[cam], (w, h), jpeg_quality)
            ims[cam] = arr
        return cls(cache.get(strings), text_index, words, ims, proprio)

    @classmethod
    def from_demos(cls, demos, config: RetrieverConfig, cache: TextCache) -> "FeatureTable":
        """From ``MicroDemo``s (or anything with those four fields)."""
        return cls.build([(d.global_instruction, d.subtask_instruction) for d in demos], [d.images for d in demos],
                         np.stack([np.asarray(d.proprio, np.float32) for d in demos]) if demos else
                         np.zeros((0, PROPRIO_DIM), np.float32), config, cache)

    @classmethod
    def from_query(cls, global_instruction: str, subtask_instruction: str, images: dict, proprio,
                   config: RetrieverConfig, cache: TextCache) -> "FeatureTable":
        for name, s in (("global_instruction", global_instruction), ("subtask_instruction", subtask_instruction)):
            if not isinstance(s, str) or not s.strip():
                raise ValueError(f"{name} must be a non-empty string")
        missing = [c for c in config.cameras if c not in images]
        if missing:
            raise ValueError(f"query images lack cameras {missing} (have {sorted(images)})")
        return cls.build([(global_instruction, subtask_instruction)], [images], np.asarray(proprio, np.float32),
                         config, cache, jpeg_quality=config.jpeg_quality)

    def inputs(self, idx) -> RetrieverInputs:
        idx = np.asarray(idx, np.int64)
        feats = self.image_features
        return RetrieverInputs(
            text=torch.from_numpy(self.text[self.text_index[idx]]),
            words=torch.from_numpy(self.words[idx]),
            images={} if feats is not None else {c: torch.from_numpy(a[idx]) for c, a in self.images.items()},
            proprio=torch.from_numpy(self.proprio[idx]),
            image_features=torch.from_numpy(feats[idx]) if feats is not None else None,
        )

    def tile(self, n: int) -> "FeatureTable":
        """``n`` rows repeating this table's rows (for timing at sizes the real data does not reach)."""
        idx = np.arange(n) % len(self)
        return FeatureTable(self.text, self.text_index[idx], self.words[idx],
                            {c: a[idx] for c, a in self.images.items()}, self.proprio[idx],
                            self.image_features[idx] if self.image_features is not None else None)


__all__ = ["MAX_WORDS", "FeatureTable", "RetrieverInputs", "decode_image"]

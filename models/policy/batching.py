"""Prompts → padded tensors: one training/validation batch from query windows and their context windows.

    batch = make_batch(queries, pool, provider, [3, 17, 42], n_context=3, builder=builder, cfg=cfg, rng=rng)
    inputs, targets, _ = mask_targets(batch.ids, batch.target_start, batch.n_targets, vocab.mask_id, rng)
    logits, loss = model(inputs, batch.images, targets, lengths=batch.lengths)

Every sample of a batch holds the same number of windows (n_context + 1), so the images stack; token sequences are
right-padded with ``<pad>`` (causal attention never lets a real token see the padding, and padding takes no loss).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from models.policy.configuration_policy import PolicyConfig
from models.policy.prompt import Prompt, PromptBuilder, Window


@dataclass
class Batch:
    ids: torch.Tensor  # (B, T) int64
    images: dict[str, torch.Tensor]  # camera → (B, W, 3, h, w) uint8
    target_start: list[int]
    n_targets: list[int]
    query_index: list[int]
    context_index: list[list[int]]

    @property
    def lengths(self) -> list[int]:
        """Each sample's prompt + target length (no padding): what ``TextActionVLM`` anchors positions to."""
        return [s + n for s, n in zip(self.target_start, self.n_targets)]


def stack_images(windows_per_sample: list[list[Window]], cameras) -> dict[str, torch.Tensor]:
    """(B, W, 3, h, w) uint8 per camera from each sample's windows (in prompt order)."""
    out = {}
    for cam in cameras:
        a = np.stack([np.stack([w.images[cam] for w in ws]) for ws in windows_per_sample])  # (B, W, h, w, 3)
        out[cam] = torch.from_numpy(np.ascontiguousarray(a.transpose(0, 1, 4, 2, 3)))
    return out


def collate(prompts: list[Prompt], pad_id: int, cameras) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    T = max(len(p.ids) for p in prompts)
    ids = torch.full((len(prompts), T), pad_id, dtype=torch.int64)
    for b, p in enumerate(prompts):
        ids[b, : len(p.ids)] = torch.from_numpy(p.ids)
    return ids, stack_images([p.windows for p in prompts], cameras)


def shift_images(images: dict[str, torch.Tensor], pad: int, rng: np.random.Generator) -> dict[str, torch.Tensor]:
    """Random-shift augmentation (DrQ; diffusion policy's crop): every image moves by up to ``pad`` px in x and y,
    edges replicated, so a feature's position is learned relative to the scene, not to fixed pixels."""
    if pad <= 0:
        return images
    out = {}
    for cam, x in images.items():
        B, W, C, H, Wd = x.shape
        flat = x.reshape(B * W, C, H, Wd).float()
        padded = torch.nn.functional.pad(flat, (pad, pad, pad, pad), mode="replicate")
        dx, dy = rng.integers(0, 2 * pad + 1, size=(2, B * W))
        crops = [padded[i, :, dy[i]: dy[i] + H, dx[i]: dx[i] + Wd] for i in range(B * W)]
        out[cam] = torch.stack(crops).round().to(torch.uint8).reshape(B, W, C, H, Wd)
    return out


def make_batch(queries, pool, provider, query_index, n_context: int, builder: PromptBuilder, cfg: PolicyConfig,
               rng: np.random.Generator | None = None, proprio_noise: float = 0.0, context_override=None,
               augment_shift: int = 0) -> Batch:
    """``rng`` draws the contexts among near candidates, the proprio noise and the image shifts (None:
    deterministic, no noise, no shift). ``context_override``: per query, explicit pool indices (diagnostics).
    ``augment_shift``: random image shift of up to this many px (training)."""
    prompts, ctx_all = [], []
    for j, qi in enumerate(query_index):
        ctx = context_override[j] if context_override is not None else (
            provider(qi, n_context, rng) if n_context else [])
        q = queries.window(qi, proprio_noise, rng)
        demos = [pool.window(c) for c in ctx]
        prompts.append(builder.build(queries.global_instruction[qi], q, demos, with_target=True))
        ctx_all.append(list(ctx))
    ids, images = collate(prompts, builder.vocab.pad_id, cfg.cameras)
    if rng is not None and augment_shift > 0:
        images = shift_images(images, augment_shift, rng)
    return Batch(ids, images, [p.target_start for p in prompts], [p.n_targets for p in prompts],
                 list(query_index), ctx_all)


__all__ = ["Batch", "collate", "make_batch", "shift_images", "stack_images"]

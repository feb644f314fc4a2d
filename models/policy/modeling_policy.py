"""``TextActionVLM``: the image tower's visual tokens placed at the prompt's ``<img>`` positions of a decoder-only
transformer that writes actions as number tokens with its ordinary next-token head (no action head, no regression).

    model = TextActionVLM(cfg, vocab_size=len(vocab), img_id=vocab.img_id)
    logits, loss = model(ids, images, targets)      # ids (B, T); images: camera → (B, W, 3, h, w) uint8
"""

from __future__ import annotations

import torch
import torch.nn as nn

from models.policy.configuration_policy import PolicyConfig
from models.policy.modeling_transformer import KVCache, Transformer
from models.policy.modeling_vision import ImageTower


class TextActionVLM(nn.Module):
    def __init__(self, cfg: PolicyConfig, vocab_size: int, img_id: int):
        super().__init__()
        self.cfg, self.img_id = cfg, img_id
        self.tower = ImageTower(cfg)
        self.transformer = Transformer(vocab_size, cfg.block_size, cfg.n_layer, cfg.n_head, cfg.n_embd, cfg.dropout)

    def visual_embeds(self, ids: torch.Tensor, images: dict[str, torch.Tensor]):
        """(mask, values) for ``Transformer.forward``: one visual token per ``<img>`` placeholder, in order."""
        mask = ids == self.img_id
        vis = self.tower(images)  # (B, n_img, C)
        n = mask.sum(dim=1)
        if not torch.all(n == vis.shape[1]):
            raise ValueError(f"prompt has {n.tolist()} <img> placeholders per sample, the images give "
                             f"{vis.shape[1]} visual tokens")
        return mask, vis.reshape(-1, vis.shape[-1])

    def position_offsets(self, lengths) -> torch.Tensor | None:
        """Per-sample position offsets for prompts whose full length (prompt + chunk) is ``lengths``: with
        ``cfg.anchor_positions`` every sequence ends at the last position of the block, so the query and its chunk
        take the same position embeddings whatever the number of demos before them; otherwise None (from 0)."""
        if not self.cfg.anchor_positions or lengths is None:
            return None
        return self.cfg.block_size - torch.as_tensor(lengths, dtype=torch.int64).view(-1)

    def forward(self, ids, images, targets=None, cache: KVCache | None = None, last_only: bool = False,
                lengths=None):
        """``lengths`` (B,): each sample's prompt + chunk length (needed with ``cfg.anchor_positions``)."""
        if self.cfg.anchor_positions and lengths is None and (cache is None or cache.offset is None):
            raise ValueError("this policy anchors positions at the end of the block: pass lengths=")
        return self.transformer(ids, targets=targets, embeds=self.visual_embeds(ids, images), cache=cache,
                                last_only=last_only, pos_offset=self.position_offsets(lengths))

    def num_params(self) -> int:
        return sum(p.numel() for p in self.parameters())


__all__ = ["TextActionVLM"]

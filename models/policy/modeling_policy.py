"""``TextActionVLM``: the image tower's visual tokens placed at the prompt's ``<img>`` positions of a decoder-only
transformer that writes actions as number tokens with its ordinary next-token head (no action head, no regression).

    model = TextActionVLM(cfg, vocab_size=len(vocab), img_id=vocab.img_id)
    logits, loss = model(ids, images, targets)      # ids (B, T); images: camera → (B, W, 3, h, w) uint8
"""

from __future__ import annotations

import math

import torch
import torch.nn as nn

from models.policy.configuration_policy import PolicyConfig
from models.policy.modeling_transformer import KVCache, Transformer
from models.policy.modeling_vision import ImageTower


def fourier_number_embeddings(bins: int, n_embd: int, std: float = 0.02) -> torch.Tensor:
    """(bins, n_embd) embeddings of the levels 0..bins-1 that know their value: sines and cosines of the level at
    geometric frequencies (from half a turn over the whole range to a turn every ~4 levels), scaled to ``std``.
    Neighbouring levels start out similar and distant ones dissimilar — what a pretrained language model's number
    tokens bring to VLA-0, and what a model learning 256 unrelated number tokens from scratch lacks."""
    u = torch.arange(bins, dtype=torch.float64)[:, None] / max(bins - 1, 1)
    half = n_embd // 2
    freqs = torch.exp(torch.linspace(math.log(0.5), math.log(max(bins / 4, 1.0)), half, dtype=torch.float64))
    ang = 2 * math.pi * u * freqs[None]
    emb = torch.zeros(bins, n_embd, dtype=torch.float64)
    emb[:, 0:2 * half:2], emb[:, 1:2 * half:2] = torch.sin(ang), torch.cos(ang)
    return (emb * std / emb.std()).float()


class TextActionVLM(nn.Module):
    def __init__(self, cfg: PolicyConfig, vocab_size: int, img_id: int, number_offset: int | None = None):
        """``number_offset``: id of level 0 (with ``cfg.number_init == "fourier"`` the number tokens' embeddings,
        tied to the output head, start as ``fourier_number_embeddings``; with ``cfg.number_embedding == "value"``
        they keep a learned linear map of those features for good, ``Transformer.add_number_values``)."""
        super().__init__()
        self.cfg, self.img_id = cfg, img_id
        self.tower = ImageTower(cfg)
        self.transformer = Transformer(vocab_size, cfg.block_size, cfg.n_layer, cfg.n_head, cfg.n_embd, cfg.dropout)
        if cfg.number_embedding == "value":
            if number_offset is None:
                raise ValueError("number_embedding='value' needs the vocabulary's number_offset")
            feats = fourier_number_embeddings(cfg.text.bins, cfg.n_embd)
            self.transformer.add_number_values(number_offset, feats / feats.std())
        if cfg.number_init == "fourier" and number_offset is not None:
            with torch.no_grad():
                w = self.transformer.wte.weight
                w[number_offset: number_offset + cfg.text.bins] = fourier_number_embeddings(cfg.text.bins, cfg.n_embd)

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

"""The RD-Encoder: text, image and proprio towers fused into one L2-normalised vector.

    model = RDEncoder(RetrieverConfig(), proprio_low, proprio_high)
    emb, _ = model(inputs)                              # (B, dim), unit length
    emb, loss = model(anchors, ContrastiveTargets(...)) # + InfoNCE over the mined positives and negatives

Read top-down: TextTower, ProprioTower, RDEncoder. The image tower is ``image_tower.CameraCNN`` (one per camera).
The frozen MiniLM vectors arrive precomputed in ``RetrieverInputs.text``; everything here is trainable.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from models.retriever.configuration_retriever import PROPRIO_DIM, RetrieverConfig
from models.retriever.features import RetrieverInputs
from models.retriever.image_tower import CameraCNN
from models.retriever.losses import info_nce
from models.retriever.text_encoder import MINILM_DIM


class TextTower(nn.Module):
    """(global, subtask) instruction → text_dim: a projection of the frozen MiniLM vectors plus a learned bag of
    words (hashed buckets), which can tell "open" from "close" where MiniLM alone scores them 0.91 alike."""

    def __init__(self, c: RetrieverConfig):
        super().__init__()
        self.use_minilm = c.text_model == "minilm"
        self.words = nn.EmbeddingBag(c.word_buckets + 1, c.word_dim, mode="mean", padding_idx=c.word_buckets)
        d_in = 2 * c.word_dim + (2 * MINILM_DIM if self.use_minilm else 0)
        self.mlp = nn.Sequential(nn.Linear(d_in, c.hidden), nn.GELU(), nn.Linear(c.hidden, c.text_dim))

    def forward(self, text: torch.Tensor, words: torch.Tensor) -> torch.Tensor:
        b = words.shape[0]
        bag = self.words(words.reshape(2 * b, -1)).reshape(b, -1)  # (B, 2 * word_dim); all-padding rows are 0
        x = torch.cat([text.reshape(b, -1), bag], dim=1) if self.use_minilm else bag
        return self.mlp(x)


class ProprioTower(nn.Module):
    """(B, 14) proprio, min–max normalised to [-1, 1] with the training split's statistics → proprio_dim."""

    def __init__(self, c: RetrieverConfig, low: np.ndarray, high: np.ndarray):
        super().__init__()
        self.register_buffer("low", torch.as_tensor(np.asarray(low, np.float32)).reshape(PROPRIO_DIM))
        self.register_buffer("high", torch.as_tensor(np.asarray(high, np.float32)).reshape(PROPRIO_DIM))
        self.mlp = nn.Sequential(nn.Linear(PROPRIO_DIM, c.proprio_dim), nn.GELU(),
                                 nn.Linear(c.proprio_dim, c.proprio_dim))

    def forward(self, proprio: torch.Tensor) -> torch.Tensor:
        x = 2.0 * (proprio - self.low) / (self.high - self.low).clamp(min=1e-6) - 1.0
        return self.mlp(x.clamp(-3.0, 3.0))


@dataclass
class ContrastiveTargets:
    """What InfoNCE compares each anchor with.

    Args:
        positives: (B) inputs of each anchor's positive P+.
        negatives: (B·N) inputs, or (B, N, dim) embeddings already computed (a memory bank, no gradient).
        negatives_mask: (B, N) bool, True where a negative is real (fewer than N available → padded slots).
        in_batch_mask: (B, B) bool, which other anchors' positives count as negatives for each anchor (the
            diagonal, each anchor's own positive, must be False); None: no in-batch negatives.
        tau: temperature.
    """

    positives: RetrieverInputs
    negatives: RetrieverInputs | torch.Tensor
    negatives_mask: torch.Tensor
    in_batch_mask: torch.Tensor | None = None
    tau: float = 0.07


class RDEncoder(nn.Module):
    def __init__(self, config: RetrieverConfig, proprio_low, proprio_high):
        super().__init__()
        self.config = c = config
        with torch.random.fork_rng():  # the init depends on config.seed only, and leaves the global RNG alone
            torch.manual_seed(c.seed)
            self.text = TextTower(c)
            self.cams = nn.ModuleDict({cam: CameraCNN(c.conv_channels, c.keypoints) for cam in c.cameras})
            self.image_proj = nn.Sequential(nn.Linear(sum(m.out_dim for m in self.cams.values()), c.image_dim),
                                            nn.GELU())
            self.proprio = ProprioTower(c, proprio_low, proprio_high)
            self.fuse = nn.Sequential(nn.Linear(c.text_dim + c.image_dim + c.proprio_dim, c.hidden), nn.GELU(),
                                      nn.Linear(c.hidden, c.dim))

    def image_features(self, images: dict[str, torch.Tensor]) -> torch.Tensor:
        """(B, F) the cameras' CNN outputs, concatenated in ``config.cameras`` order."""
        return torch.cat([self.cams[cam](images[cam]) for cam in self.config.cameras], dim=1)

    def freeze_cnns(self) -> None:
        """Stop training the cameras' CNNs (``MiningConfig.freeze_cnn_after``): their outputs may then be cached."""
        for p in self.cams.parameters():
            p.requires_grad_(False)

    @property
    def cnns_frozen(self) -> bool:
        return not any(p.requires_grad for p in self.cams.parameters())

    def embed(self, x: RetrieverInputs) -> torch.Tensor:
        """(B, dim) unit vectors."""
        img = x.image_features if x.image_features is not None else self.image_features(x.images)
        h = torch.cat([self.text(x.text, x.words), self.image_proj(img), self.proprio(x.proprio)], dim=1)
        return F.normalize(self.fuse(h), dim=-1)

    def forward(self, anchors: RetrieverInputs, targets: ContrastiveTargets | None = None):
        e_a = self.embed(anchors)  # (B, dim)
        if targets is None:
            return e_a, None
        b, d = e_a.shape
        e_p = self.embed(targets.positives)  # (B, dim)
        neg = targets.negatives
        e_n = neg if isinstance(neg, torch.Tensor) else self.embed(neg).reshape(b, -1, d)  # (B, N, dim)
        extra = e_p if targets.in_batch_mask is not None else None
        loss = info_nce(e_a, e_p, e_n, targets.tau, targets.negatives_mask, extra, targets.in_batch_mask)
        return e_a, loss


__all__ = ["ContrastiveTargets", "ProprioTower", "RDEncoder", "TextTower"]

"""The completion detector network: one small CNN per camera (spatial-softmax keypoints + pooled features), a proprio
MLP and a subtask-instruction code, fused by an MLP into one logit of p(the subtask is complete).

    net = CompletionNet(DetectorConfig.baby())
    logits, loss = net(images, proprio, text_vec, word_ids, targets)   # targets (B,) in {0, 1}; loss None without

Inputs are already prepared (``detector.py``): images camera → (B, 3, H, W) float in [0, 1] at the config's sizes,
proprio (B, 14) normalised, text_vec (B, 384) MiniLM vectors (zeros for text_model "none"), word_ids (B, W) hashed
word ids padded with ``word_buckets``.
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from models.coord_grid import coord_grid
from models.planner.configuration_detector import PROPRIO_DIM, DetectorConfig
from models.retriever.text_encoder import MINILM_DIM


class CameraTower(nn.Module):
    """(B, 3, H, W) → (B, 2K + C): K keypoints' expected (x, y) and the mean of the last feature map."""

    def __init__(self, channels: tuple[int, int, int], keypoints: int):
        super().__init__()
        c1, c2, c3 = channels
        self.conv1 = nn.Conv2d(3, c1, 5, stride=2, padding=2)
        self.conv2 = nn.Conv2d(c1, c2, 3, stride=2, padding=1)
        self.conv3 = nn.Conv2d(c2, c3, 3, stride=2, padding=1)
        self.to_kp = nn.Conv2d(c3, keypoints, 1)
        self.out_dim = 2 * keypoints + c3

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = F.relu(self.conv1(x * 2.0 - 1.0))
        x = F.relu(self.conv2(x))
        x = F.relu(self.conv3(x))  # (B, C, h, w)
        b, _, h, w = x.shape
        att = torch.softmax(self.to_kp(x).flatten(2), dim=-1)  # (B, K, h*w)
        grid = coord_grid(h, w, x.device).flatten(1)  # (2, h*w)
        kp = torch.einsum("bkn,cn->bkc", att, grid).flatten(1)  # (B, 2K)
        return torch.cat([kp, x.mean(dim=(2, 3))], dim=1)


class CompletionNet(nn.Module):
    def __init__(self, config: DetectorConfig):
        super().__init__()
        self.config = c = config
        self.towers = nn.ModuleDict({cam: CameraTower(c.conv_channels, c.keypoints) for cam in c.cameras})
        self.words = nn.EmbeddingBag(c.word_buckets + 1, c.word_dim, mode="mean", padding_idx=c.word_buckets)
        self.text = nn.Linear(MINILM_DIM + c.word_dim, c.text_dim)
        self.proprio = nn.Sequential(nn.Linear(PROPRIO_DIM, c.proprio_dim), nn.ReLU(),
                                     nn.Linear(c.proprio_dim, c.proprio_dim))
        fused = sum(t.out_dim for t in self.towers.values()) + c.text_dim + c.proprio_dim
        self.head = nn.Sequential(nn.Linear(fused, c.hidden), nn.ReLU(), nn.Dropout(c.dropout),
                                  nn.Linear(c.hidden, c.hidden), nn.ReLU(), nn.Linear(c.hidden, 1))

    def forward(self, images: dict[str, torch.Tensor], proprio: torch.Tensor, text_vec: torch.Tensor,
                word_ids: torch.Tensor, targets: torch.Tensor | None = None):
        img = [self.towers[cam](images[cam]) for cam in self.config.cameras]
        txt = F.relu(self.text(torch.cat([text_vec, self.words(word_ids)], dim=1)))
        x = torch.cat([*img, txt, F.relu(self.proprio(proprio))], dim=1)
        logits = self.head(x).squeeze(1)  # (B,)
        loss = None if targets is None else F.binary_cross_entropy_with_logits(logits, targets.float())
        return logits, loss


__all__ = ["CameraTower", "CompletionNet"]

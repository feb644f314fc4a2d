"""Image tower: per camera a small CNN over RGB + coordinate channels ending in spatial-softmax keypoints.

    cnn = CameraCNN(channels=(16, 32), keypoints=16)
    feats = cnn(images)     # (B, 3, H, W) uint8 → (B, 2 * keypoints + channels[-1])

Why keypoints: a nearest-neighbour replay over 40x30 overhead pixels hardly encoded *where* the cube is
(shared/NOTES.md). Spatial softmax (Levine et al. 2016) turns each of K feature maps into a probability over pixels
and returns its expected (x, y) in [-1, 1] — a colour-selective map over the cube becomes the cube's position, a
number the fusion MLP can compare directly. Two coordinate channels (CoordConv) let the convolutions themselves
see where they are. A global average of the last conv layer adds "what is visible" (e.g. whether the drawer is open).
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from models.coord_grid import coord_grid


class SpatialSoftmax(nn.Module):
    """(B, K, H, W) feature maps → (B, 2K) expected (x, y) of each map's softmax, with a learned temperature."""

    def __init__(self):
        super().__init__()
        self.log_temp = nn.Parameter(torch.zeros(()))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, k, h, w = x.shape
        p = torch.softmax(x.reshape(b, k, h * w) / self.log_temp.exp(), dim=-1)  # (B, K, HW)
        grid = coord_grid(h, w, x.device).reshape(2, h * w)  # (2, HW)
        return torch.einsum("bkn,cn->bkc", p, grid).reshape(b, 2 * k)  # (B, 2K): x0, y0, x1, y1, ...


class CameraCNN(nn.Module):
    """Conv(5→c1, 3x3) → ReLU → Conv(c1→c2, 3x3, stride 2) → ReLU → 1x1 → K keypoints; + mean of the c2 maps."""

    def __init__(self, channels: tuple[int, int] = (16, 32), keypoints: int = 16):
        super().__init__()
        c1, c2 = channels
        self.conv1 = nn.Conv2d(5, c1, 3, padding=1)
        self.conv2 = nn.Conv2d(c1, c2, 3, stride=2, padding=1)
        self.kp = nn.Conv2d(c2, keypoints, 1)
        self.softmax = SpatialSoftmax()
        self.out_dim = 2 * keypoints + c2

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        b, _, h, w = images.shape
        x = images.float() / 255.0 - 0.5  # (B, 3, H, W)
        x = torch.cat([x, coord_grid(h, w, x.device).expand(b, 2, h, w)], dim=1)  # (B, 5, H, W)
        x = F.relu(self.conv1(x))
        x = F.relu(self.conv2(x))  # (B, c2, H/2, W/2)
        return torch.cat([self.softmax(self.kp(x)), x.mean(dim=(2, 3))], dim=1)


__all__ = ["CameraCNN", "SpatialSoftmax"]

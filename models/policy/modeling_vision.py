"""The image tower: each camera image → a few visual tokens that say *where* things are.

Per camera a small CNN reads the RGB image plus two coordinate channels (x, y in [-1, 1], CoordConv), then a 1x1
conv makes ``tokens_per_image × keypoints_per_token`` heat maps; a spatial softmax turns each into a keypoint: its
expected image position (x, y) and its peak (how sure). A visual token is a linear map of one group of keypoints plus
a camera embedding. Positions, not pooled appearance, are what reach the transformer, so a policy that needs to know
where the cube is cannot get by on colour statistics (Levine et al. 2016, "End-to-End Training of Deep Visuomotor
Policies"; NOTES: keypoint tokens beat 4x4 feature-map tokens in a first closed-loop probe).

    tower = ImageTower(cfg)
    tokens = tower({"overhead": (B, W, 3, H, W) uint8, ...})     # (B, W * n_cam * tokens_per_image, n_embd)

``prepare_image`` (numpy) resizes a camera frame to the size the tower reads; the training cache and inference use
the same function.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch
import torch.nn as nn
from torch.nn import functional as F

from models.coord_grid import coord_grid
from models.policy.configuration_policy import PolicyConfig


def prepare_image(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(H, W, 3) uint8 RGB → (h, w, 3) uint8 at ``size`` = (w, h), area-filtered."""
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"expected an (H, W, 3) RGB image, got shape {image.shape}")
    if image.dtype != np.uint8:
        raise ValueError(f"expected uint8 pixels, got {image.dtype}")
    w, h = size
    if image.shape[:2] == (h, w):
        return np.ascontiguousarray(image)
    return cv2.resize(image, (w, h), interpolation=cv2.INTER_AREA)


class SpatialSoftmax(nn.Module):
    """(N, K, h, w) heat maps → (N, K, 3): expected x, expected y, and the softmax peak (scaled by h*w)."""

    def __init__(self):
        super().__init__()
        self.log_temperature = nn.Parameter(torch.zeros(()))

    def forward(self, maps):
        N, K, h, w = maps.shape
        attn = F.softmax(maps.reshape(N, K, h * w) / self.log_temperature.exp(), dim=-1)  # (N, K, hw)
        grid = coord_grid(h, w, maps.device).reshape(2, h * w)  # (2, hw)
        xy = torch.einsum("nkp,cp->nkc", attn, grid)  # (N, K, 2)
        peak = attn.max(dim=-1).values * (h * w) / 100.0  # ~0.01 for a flat map, larger for a sharp one
        return torch.cat([xy, peak.unsqueeze(-1)], dim=-1)


class CameraEncoder(nn.Module):
    """One camera: CoordConv CNN → keypoints → ``tokens_per_image`` tokens of width ``n_embd``."""

    def __init__(self, channels: tuple[int, ...], tokens: int, keypoints_per_token: int, n_embd: int,
                 strides: tuple[int, ...] = (2, 2)):
        super().__init__()
        layers, c_in = [], 3 + 2
        for i, c in enumerate(channels):
            stride = strides[i] if i < len(strides) else 1
            layers += [nn.Conv2d(c_in, c, 5 if i == 0 else 3, stride=stride, padding=2 if i == 0 else 1),
                       nn.GroupNorm(1, c), nn.GELU()]
            c_in = c
        self.cnn = nn.Sequential(*layers)
        self.keypoints = nn.Conv2d(c_in + 2, tokens * keypoints_per_token, 1)  # coordinates again before the maps
        self.softmax = SpatialSoftmax()
        self.tokens, self.kpt = tokens, keypoints_per_token
        self.proj = nn.Linear(3 * keypoints_per_token, n_embd)
        self.token_emb = nn.Parameter(torch.zeros(tokens, n_embd))
        self.register_buffer("mean", torch.tensor([0.5, 0.5, 0.5]).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor([0.25, 0.25, 0.25]).view(1, 3, 1, 1), persistent=False)

    def forward(self, images):
        """images (N, 3, H, W) uint8 → (N, tokens, n_embd)."""
        N, _, H, W = images.shape
        x = (images.float() / 255.0 - self.mean) / self.std
        x = torch.cat([x, coord_grid(H, W, x.device).expand(N, 2, H, W)], dim=1)
        f = self.cnn(x)
        h, w = f.shape[-2:]
        f = torch.cat([f, coord_grid(h, w, f.device).expand(N, 2, h, w)], dim=1)
        kp = self.softmax(self.keypoints(f))  # (N, tokens * kpt, 3)
        kp = kp.reshape(N, self.tokens, self.kpt * 3)
        return self.proj(kp) + self.token_emb


class ImageTower(nn.Module):
    """All cameras of all windows of a prompt → visual tokens in prompt order (window, camera, token)."""

    def __init__(self, cfg: PolicyConfig):
        super().__init__()
        self.cameras = cfg.cameras
        self.sizes = cfg.image_sizes
        self.encoders = nn.ModuleDict({cam: CameraEncoder(cfg.vision_channels, cfg.tokens_per_image,
                                                          cfg.keypoints_per_token, cfg.n_embd, cfg.vision_strides)
                                       for cam in cfg.cameras})
        self.camera_emb = nn.Parameter(torch.zeros(len(cfg.cameras), cfg.n_embd))

    def forward(self, images: dict[str, torch.Tensor]) -> torch.Tensor:
        """images: camera → (B, W, 3, H, W) uint8 (W windows per sample) → (B, W * n_cam * tokens, n_embd)."""
        out = []
        for i, cam in enumerate(self.cameras):
            x = images[cam]
            B, W = x.shape[:2]
            w, h = self.sizes[cam]
            if tuple(x.shape[2:]) != (3, h, w):
                raise ValueError(f"images[{cam!r}]: expected (B, W, 3, {h}, {w}), got {tuple(x.shape)}")
            t = self.encoders[cam](x.reshape(B * W, *x.shape[2:]))  # (B*W, tokens, C)
            out.append((t + self.camera_emb[i]).reshape(B, W, t.shape[1], -1))
        return torch.cat(out, dim=2).reshape(B, -1, out[0].shape[-1])  # window-major, then camera, then token


__all__ = ["CameraEncoder", "ImageTower", "SpatialSoftmax", "prepare_image"]

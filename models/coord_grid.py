"""Pixel-centre coordinate channels for CoordConv and spatial-softmax image towers (the policy's and the retriever's)."""

from __future__ import annotations

import torch


def coord_grid(h: int, w: int, device=None) -> torch.Tensor:
    """(2, H, W): x and y pixel-centre coordinates in [-1, 1]."""
    ys = torch.linspace(-1.0, 1.0, h, device=device)
    xs = torch.linspace(-1.0, 1.0, w, device=device)
    gy, gx = torch.meshgrid(ys, xs, indexing="ij")
    return torch.stack([gx, gy])


__all__ = ["coord_grid"]

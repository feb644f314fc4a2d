"""InfoNCE (paper eq. L_CL): −log exp(e_A·e_P/τ) / (exp(e_A·e_P/τ) + Σ_i exp(e_A·e_Ni/τ)), averaged over anchors.

    loss = info_nce(anchors, positives, negatives, tau=0.07)               # (B, D), (B, D), (B, N, D)
    loss = info_nce(anchors, positives, negatives, extra=pos, extra_mask=m)  # + in-batch negatives (B, B) mask

Embeddings are expected L2-normalised (the dot product is the cosine). ``negatives_mask`` (B, N) marks real
negatives (an anchor with fewer than N phase-misaligned candidates pads with masked slots); ``extra`` (M, D) are
negatives shared by every anchor (e.g. the batch's positives) and ``extra_mask`` (B, M) says which ones count for
which anchor.
"""

from __future__ import annotations

import torch


def info_nce(anchors: torch.Tensor, positives: torch.Tensor, negatives: torch.Tensor, tau: float = 0.07,
             negatives_mask: torch.Tensor | None = None, extra: torch.Tensor | None = None,
             extra_mask: torch.Tensor | None = None) -> torch.Tensor:
    if tau <= 0:
        raise ValueError(f"tau must be > 0, got {tau}")
    b, d = anchors.shape
    if positives.shape != (b, d) or negatives.ndim != 3 or negatives.shape[0] != b or negatives.shape[2] != d:
        raise ValueError(f"shapes: anchors {tuple(anchors.shape)}, positives {tuple(positives.shape)}, "
                         f"negatives {tuple(negatives.shape)}; want (B, D), (B, D), (B, N, D)")
    pos = (anchors * positives).sum(-1, keepdim=True)  # (B, 1)
    neg = torch.einsum("bd,bnd->bn", anchors, negatives)  # (B, N)
    if negatives_mask is not None:
        neg = neg.masked_fill(~negatives_mask.bool(), float("-inf"))
    logits = [pos, neg]
    if extra is not None:
        ext = anchors @ extra.T  # (B, M)
        if extra_mask is not None:
            ext = ext.masked_fill(~extra_mask.bool(), float("-inf"))
        logits.append(ext)
    logits = torch.cat(logits, dim=1) / tau  # (B, 1 + N [+ M]); the positive is column 0
    return (torch.logsumexp(logits, dim=1) - logits[:, 0]).mean()


__all__ = ["info_nce"]

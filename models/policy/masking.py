"""Target Action Masking (ICI-VLA §VLA Fine-Tuning with Target Action Masking).

For each training sample, a set M of positions among the *query's target action tokens* is replaced by ``<mask>``
in the input, and the loss is taken only on the unmasked targets U:

    L_act = - Σ_{j ∈ U} log π(a_j | I_q, E*, ã_{<j})        ã = the target with M replaced by <mask>

so an unmasked token is predicted from a prefix with corrupted earlier action tokens. Demonstration tokens, the
instruction, images and proprio are never masked, and nothing outside the target carries a loss.

Mask-ratio distribution (``PolicyConfig.mask_ratio_max``, ``p_unmasked``): with probability ``p_unmasked`` a
sample is left clean; otherwise its ratio is Uniform(0, mask_ratio_max) and round(ratio × n_targets) positions are
drawn without replacement. Defaults 0.4 / 0.1 follow VLA-0 (see ``configuration_policy``).
"""

from __future__ import annotations

import numpy as np
import torch

IGNORE = -1  # target id that takes no loss (``Transformer.forward``'s ignore_index)


def sample_mask_ratio(rng: np.random.Generator, ratio_max: float, p_unmasked: float) -> float:
    if rng.random() < p_unmasked:
        return 0.0
    return float(rng.uniform(0.0, ratio_max))


def target_positions(target_start: int, n_targets: int) -> np.ndarray:
    return np.arange(target_start, target_start + n_targets)


def mask_targets(ids: torch.Tensor, target_start: list[int], n_targets: list[int], mask_id: int,
                 rng: np.random.Generator | None, ratio_max: float = 0.4,
                 p_unmasked: float = 0.1) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Inputs and next-token targets for a right-padded batch.

    Args:
        ids: (B, T) token ids (the full sequence, targets included).
        target_start, n_targets: per sample, where its target action tokens are.
        rng: None → no masking (the naive-ICL / no-context variants, and validation).
    Returns:
        inputs (B, T): ``ids`` with the masked target positions set to ``mask_id``;
        targets (B, T): targets[b, t] = ids[b, t + 1] where t + 1 is an unmasked target position, else IGNORE;
        masked (B, T) bool: the positions that were masked.
    """
    B, T = ids.shape
    inputs = ids.clone()
    targets = torch.full_like(ids, IGNORE)
    masked = torch.zeros(B, T, dtype=torch.bool)
    for b in range(B):
        pos = target_positions(target_start[b], n_targets[b])
        if len(pos) and pos[-1] >= T:
            raise ValueError(f"sample {b}: target positions run past the sequence ({pos[-1]} >= {T})")
        m = np.zeros(0, np.int64)
        if rng is not None and len(pos):
            n_mask = int(round(sample_mask_ratio(rng, ratio_max, p_unmasked) * len(pos)))
            m = np.sort(rng.choice(pos, size=n_mask, replace=False)) if n_mask else m
        keep = np.setdiff1d(pos, m)
        masked[b, torch.from_numpy(m)] = True
        inputs[b, torch.from_numpy(m)] = mask_id
        keep_t = torch.from_numpy(keep)
        targets[b, keep_t - 1] = ids[b, keep_t]
    return inputs, targets, masked


__all__ = ["IGNORE", "mask_targets", "sample_mask_ratio", "target_positions"]

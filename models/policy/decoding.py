"""Greedy decoding constrained to the action grammar, with a preallocated KV cache and a per-chunk confidence.

The grammar of a chunk is exactly ``k × 14`` number tokens (the vocabulary has one token per level 0..bins-1), so
constraining is one mask: at every step only number tokens may win. Every output therefore parses with
``TextActionCodec.decode_actions`` as an exact chunk (no padding, cutting or clipping).

Confidence of a chunk (returned with it):
    confidence      = mean over the k × 14 generated tokens of p(chosen token), the probability the model's full
                      softmax (all tokens, before the constraint) gives the token it wrote;
    confidence_min  = the smallest of those probabilities (the least sure number);
    confidence_near = mean over tokens of the probability mass within ±``near`` levels of the chosen one: with 256
                      levels a well-trained model spreads mass over neighbouring bins, so this reads "how sure of the
                      value to within ~``near`` bins" where p(chosen) reads "how sure of the exact bin".
All three are in [0, 1]; the runtime may refresh the context when ``confidence`` falls below a threshold (the paper
uses 0.65 for its own, differently scaled, model).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch.nn import functional as F


@dataclass
class DecodeOutput:
    levels: np.ndarray  # (n,) int levels 0..bins-1
    probs: np.ndarray  # (n,) p(chosen) under the unconstrained softmax
    near: np.ndarray  # (n,) mass within ±near levels of the chosen one
    prefill_s: float = 0.0
    decode_s: float = 0.0

    @property
    def confidence(self) -> float:
        return float(self.probs.mean()) if len(self.probs) else 0.0

    @property
    def confidence_min(self) -> float:
        return float(self.probs.min()) if len(self.probs) else 0.0

    @property
    def confidence_near(self) -> float:
        return float(self.near.mean()) if len(self.near) else 0.0


@torch.inference_mode()
def generate_numbers(model, ids: torch.Tensor, images: dict, n: int, number_offset: int, bins: int,
                     near: int = 2, first: int | None = None) -> DecodeOutput:
    """Greedy-decode ``n`` number tokens after the prompt ``ids`` (1, T) with ``model`` (a ``TextActionVLM``);
    with ``first``, only the first ``first`` of them (the model still reads the sequence as ``n`` long: its
    positions count from the sequence's end, so the first tokens are the ones a full decode writes).

    One prefill of the prompt into a KV cache, then one token at a time against the cache."""
    import time

    if ids.shape[0] != 1:
        raise ValueError("generate_numbers decodes one prompt at a time (batch 1)")
    net = model.transformer
    total, n = n, n if first is None else min(int(first), n)
    if ids.shape[1] + total > net.block_size:
        raise ValueError(f"prompt {ids.shape[1]} + chunk {total} tokens exceed block_size {net.block_size}")
    was_training = model.training
    model.eval()
    cache = net.new_cache(batch=1)
    t0 = time.perf_counter()
    logits, _ = model(ids, images, cache=cache, last_only=True, lengths=[ids.shape[1] + total])
    t1 = time.perf_counter()
    levels = np.empty(n, np.int64)
    probs = np.empty(n, np.float32)
    nears = np.empty(n, np.float32)
    lo, hi = number_offset, number_offset + bins
    for j in range(n):
        p = F.softmax(logits[0, -1].float(), dim=-1)
        num = p[lo:hi]
        lvl = int(torch.argmax(num))  # constrained greedy: the best number token
        levels[j] = lvl
        probs[j] = float(num[lvl])
        nears[j] = float(num[max(lvl - near, 0): lvl + near + 1].sum())
        if j == n - 1:
            break
        nxt = torch.tensor([[lo + lvl]], dtype=ids.dtype, device=ids.device)
        logits, _ = net(nxt, cache=cache)
    t2 = time.perf_counter()
    model.train(was_training)
    return DecodeOutput(levels, probs, nears, prefill_s=t1 - t0, decode_s=t2 - t1)


__all__ = ["DecodeOutput", "generate_numbers"]

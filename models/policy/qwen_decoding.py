"""Numbers-only greedy decoding of a Hugging Face Qwen3-VL model (the backend's ``infer``).

Decoding. ``generate_numbers_hf``: one prefill (``logits_to_keep=1``), then one token at a time against the model's
own KV cache (``DynamicCache``), each step the best *number* token, so a chunk is exactly k × 14 numbers and always
parses with ``TextActionCodec``. ``generate_numbers_hf_generate`` does the same through ``model.generate`` with a
``LogitsProcessor`` (a cross-check and a speed peer).
"""

from __future__ import annotations

import time

import numpy as np
import torch
from torch.nn import functional as F

from models.policy.decoding import DecodeOutput
from models.policy.qwen_tokens import require_transformers


@torch.inference_mode()
def generate_numbers_hf(model, inputs: dict, n: int, number_ids: torch.Tensor, near: int = 2) -> DecodeOutput:
    """Greedy-decode ``n`` number tokens after one prompt (batch 1) with the model's own KV cache.

    ``number_ids`` (bins,): the token id of each level. Confidence as in ``decoding``: p(chosen) under the full,
    unconstrained softmax, its minimum, and the mass within ±``near`` levels."""
    if inputs["input_ids"].shape[0] != 1:
        raise ValueError("generate_numbers_hf decodes one prompt at a time (batch 1)")
    was_training = model.training
    model.eval()
    number_ids = number_ids.to(inputs["input_ids"].device)
    t0 = time.perf_counter()
    out = model(**inputs, use_cache=True, logits_to_keep=1)
    t1 = time.perf_counter()
    cache = out.cache
    levels, probs, nears = np.empty(n, np.int64), np.empty(n, np.float32), np.empty(n, np.float32)
    for j in range(n):
        p = F.softmax(out.logits[0, -1].float(), dim=-1)
        num = p[number_ids]
        lvl = int(torch.argmax(num))
        levels[j], probs[j] = lvl, float(num[lvl])
        nears[j] = float(num[max(lvl - near, 0): lvl + near + 1].sum())
        if j == n - 1:
            break
        out = model(input_ids=number_ids[lvl].view(1, 1), cache=cache, use_cache=True, logits_to_keep=1)
        cache = out.cache
    t2 = time.perf_counter()
    model.train(was_training)
    return DecodeOutput(levels, probs, nears, prefill_s=t1 - t0, decode_s=t2 - t1)


@torch.inference_mode()
def generate_numbers_hf_generate(model, inputs: dict, n: int, number_ids: torch.Tensor, pad_id: int) -> np.ndarray:
    """The same greedy numbers-only chunk through ``model.generate`` and a ``LogitsProcessor`` → levels (n,)."""
    hf = require_transformers()
    allowed = torch.full((model.config.text_config.vocab_size,), float("-inf"))
    allowed[number_ids] = 0.0

    class NumbersOnly(hf.LogitsProcessor):
        def __call__(self, input_ids, scores):
            return scores + allowed.to(scores.device, scores.dtype)

    seq = model.generate(**inputs, max_new_tokens=n, min_new_tokens=n, do_sample=False, num_beams=1,
                         logits_processor=hf.LogitsProcessorList([NumbersOnly()]), pad_token_id=pad_id,
                         eos_token_id=None)
    gen = seq[0, inputs["input_ids"].shape[1]:].cpu()
    lut = {int(t): i for i, t in enumerate(number_ids.tolist())}
    return np.array([lut[int(t)] for t in gen], np.int64)


__all__ = ["generate_numbers_hf", "generate_numbers_hf_generate"]

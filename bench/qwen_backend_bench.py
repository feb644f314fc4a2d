"""Chunk latency of the Qwen3-VL backend against our own KV-cache decoder, same width/depth/heads, same run.

    python bench/qwen_backend_bench.py                 # → results/qwen_backend_bench.json

Both policies use the default ``PolicyConfig`` (k=8 → 112 number tokens a chunk, 3 demos) with random weights.
The Qwen3-VL is built from a config (no download) at our default decoder's size: hidden 128, 4 layers, 4 heads
(full KV heads), gated MLP 341 (= the parameters of our 4x GELU MLP), plus a small vision tower (2 blocks, width
64, patch 16, merge 2). Measured, alternating, median (and best) of ``--reps`` after a warm-up, torch threads fixed:

    decode_*        decoding alone after the *same* prompt length L (the Qwen prompt's length, as text ids): our
                    ``Transformer`` with its preallocated cache vs ``generate_numbers_hf`` (Qwen3-VL, HF
                    ``DynamicCache``, our loop) vs ``model.generate`` with a numbers-only ``LogitsProcessor``;
    infer_*         one whole ``infer`` (prompt building, image tower / image processor, prefill, decoding) of
                    ``TextActionPolicy`` vs ``QwenTextActionPolicy`` (their prompts differ in length: Qwen's image
                    tokens are patches, ours are keypoint tokens; both lengths are reported).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch


from app.commands.provenance import write_result
from bench.policy_bench import _policy_and_prompt, ours_decode
from models.policy.configuration_policy import PolicyConfig
from models.policy.qwen_backend import QwenTextActionPolicy
from models.policy.qwen_decoding import generate_numbers_hf, generate_numbers_hf_generate


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--reps", type=int, default=7)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--demos", type=int, default=3)
    ap.add_argument("--out", default="results/qwen_backend_bench.json")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    import transformers

    cfg = PolicyConfig()
    ours, obs, demos = _policy_and_prompt(cfg, args.demos)
    instr = [obs["instruction"], obs["subtask_instruction"]]
    qwen = QwenTextActionPolicy.create(cfg, ours.stats, instr, hidden=cfg.n_embd, layers=cfg.n_layer,
                                       heads=cfg.n_head, kv_heads=cfg.n_head, vision_hidden=64, vision_depth=2,
                                       patch=16, intermediate=8 * cfg.n_embd // 3)
    n = cfg.text.numbers_per_chunk
    ids_ours, _ = ours.prompt_tensors(obs, demos)
    qb = qwen.prompt_inputs(obs, demos)
    L = qb.input_ids.shape[1]
    net = ours.model.transformer.eval()
    lo, hi = ours.vocab.number_offset, ours.vocab.number_offset + cfg.text.bins
    # the same prompt length L for the decoders alone: text ids (no images) of that length
    g = torch.Generator().manual_seed(0)
    text_ids = torch.randint(len(ours.vocab.tokens) - len(ours.vocab.word_list), len(ours.vocab), (1, L),
                             generator=g)
    if L + n > net.block_size:
        raise SystemExit(f"prompt {L} + {n} exceeds our decoder's block_size {net.block_size}")
    text_inputs = {"input_ids": text_ids}

    def dec_ours():
        assert len(ours_decode(net, text_ids, n, lo, hi)) == n

    def dec_qwen_loop():
        assert len(generate_numbers_hf(qwen.model, text_inputs, n, qwen.number_ids).levels) == n

    def dec_qwen_generate():
        assert len(generate_numbers_hf_generate(qwen.model, text_inputs, n, qwen.number_ids, qwen.pad_id)) == n

    def inf_ours():
        ours.infer(obs, demos)

    def inf_qwen():
        qwen.infer(obs, demos)

    fns = {"decode_ours": dec_ours, "decode_qwen_loop": dec_qwen_loop, "decode_qwen_generate": dec_qwen_generate,
           "infer_ours": inf_ours, "infer_qwen": inf_qwen}
    for f in fns.values():  # warm-up
        f()
    times = {k: [] for k in fns}
    for _ in range(args.reps):
        for k, f in fns.items():
            t = time.perf_counter()
            f()
            times[k].append(time.perf_counter() - t)
    med = {k: statistics.median(v) for k, v in times.items()}
    best = {k: min(v) for k, v in times.items()}
    q_out = qwen.infer(obs, demos)
    result = {
        "threads": args.threads, "reps": args.reps, "demos": args.demos, "generated_tokens": n,
        "load_avg_1min": os.getloadavg()[0],
        "prompt_tokens": {"ours": int(ids_ours.shape[1]), "qwen": int(L), "decode_only": int(L)},
        "model": {"ours_decoder_params": sum(p.numel() for p in net.parameters()),
                  "ours_policy_params": ours.model.num_params(),
                  "qwen_params": sum(p.numel() for p in qwen.model.parameters()),
                  "qwen_text": {"hidden": cfg.n_embd, "layers": cfg.n_layer, "heads": cfg.n_head,
                                "kv_heads": cfg.n_head, "intermediate": 8 * cfg.n_embd // 3},
                  "qwen_vision": {"depth": 2, "hidden": 64, "patch": 16, "merge": 2},
                  "qwen_image_tokens": qwen.image_tokens},
        "median_s": med, "best_s": best, "times_s": times,
        "decode_ratio_qwen_loop_vs_ours": med["decode_qwen_loop"] / med["decode_ours"],
        "decode_ratio_qwen_generate_vs_ours": med["decode_qwen_generate"] / med["decode_ours"],
        "infer_ratio_qwen_vs_ours": med["infer_qwen"] / med["infer_ours"],
        "qwen_infer_timing_last": q_out["timing"],
        "versions": {"torch": torch.__version__, "transformers": transformers.__version__},
        "note": "random weights; CPU; a loaded shared 2-core machine (see load_avg_1min). Our decoder's d128 width "
                "is the one compared; a real Qwen3-VL-4B needs a GPU and is not measured here.",
    }
    write_result(args.out, result)
    print(f"prompt: ours {ids_ours.shape[1]} tokens, qwen {L} tokens; chunk {n} tokens; {args.threads} thread(s); "
          f"median of {args.reps} (load {result['load_avg_1min']:.1f})")
    for k in fns:
        print(f"  {k:22s} {med[k] * 1e3:8.1f} ms/chunk   best {best[k] * 1e3:8.1f}")
    print(f"  decode: qwen loop {result['decode_ratio_qwen_loop_vs_ours']:.2f}x ours, qwen generate "
          f"{result['decode_ratio_qwen_generate_vs_ours']:.2f}x ours; infer: {result['infer_ratio_qwen_vs_ours']:.2f}x")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

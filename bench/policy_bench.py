"""Chunk latency of the policy's KV-cache decoder against HF ``transformers`` ``generate`` on a same-size model.

    python bench/policy_bench.py                       # → results/policy_bench.json

Both decoders get the same prompt length (the default policy's prompt with 3 demos) and write the same number of
tokens (one chunk, k × 14 = 112) greedily, constrained to the number tokens (ours: a slice of the logits; HF: a
``LogitsProcessor`` that masks every other token). The peer is ``GPT2LMHeadModel`` built from a ``GPT2Config`` of
equal width, depth, heads, vocabulary and context (no download) — the same architecture as our decoder — with its
own KV cache (``use_cache=True``). Measured in the same process, alternating, median (and best) of ``--reps`` after a warm-up;
torch threads fixed (``--threads``). Also reported: one full ``TextActionPolicy.infer`` (image tower + prompt +
decoding) of the default config with random weights.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch


from app.commands.provenance import write_result
from models.policy.configuration_policy import PolicyConfig
from models.policy.policy import TextActionPolicy
from models.policy.prompt import Window
from models.normalization import NormStats


def _policy_and_prompt(cfg: PolicyConfig, n_demos: int):
    rng = np.random.default_rng(0)
    stats = NormStats.fit([rng.uniform(-1, 1, (64, 14))], [rng.uniform(-1, 1, (64, 14))])
    instr = ["pick up the red cube and lift it", "grasp the red cube with the right gripper"]
    pol = TextActionPolicy.create(cfg, stats, instr)

    def window():
        return Window(instr[1], rng.uniform(-1, 1, 14), {c: rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
                                                         for c, (w, h) in cfg.image_sizes.items()},
                      rng.uniform(-1, 1, (cfg.text.chunk_len, 14)))
    q = window()
    obs = {"images": q.images, "proprio": q.proprio, "instruction": instr[0], "subtask_instruction": instr[1]}
    return pol, obs, [window() for _ in range(n_demos)]


@torch.inference_mode()
def ours_decode(net, ids, n, lo, hi):
    """Our decoder alone on token ids: prefill into the preallocated cache, then n constrained greedy steps."""
    cache = net.new_cache(1)
    logits, _ = net(ids, cache=cache, last_only=True)
    out = []
    for j in range(n):
        tok = int(torch.argmax(logits[0, -1, lo:hi])) + lo
        out.append(tok)
        if j < n - 1:
            logits, _ = net(torch.tensor([[tok]]), cache=cache)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--reps", type=int, default=15)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--demos", type=int, default=3)
    ap.add_argument("--out", default="results/policy_bench.json")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    from transformers import GPT2Config, GPT2LMHeadModel, LogitsProcessor, LogitsProcessorList

    cfg = PolicyConfig()
    pol, obs, demos = _policy_and_prompt(cfg, args.demos)
    ids, _ = pol.prompt_tensors(obs, demos)
    T, n = ids.shape[1], cfg.text.numbers_per_chunk
    lo, hi = pol.vocab.number_offset, pol.vocab.number_offset + cfg.text.bins
    net = pol.model.transformer.eval()
    hf = GPT2LMHeadModel(GPT2Config(vocab_size=len(pol.vocab), n_positions=cfg.block_size, n_embd=cfg.n_embd,
                                    n_layer=cfg.n_layer, n_head=cfg.n_head, resid_pdrop=0.0, embd_pdrop=0.0,
                                    attn_pdrop=0.0, bos_token_id=pol.vocab.bos_id, eos_token_id=pol.vocab.eos_id,
                                    pad_token_id=pol.vocab.pad_id)).eval()
    allowed = torch.full((len(pol.vocab),), float("-inf"))
    allowed[lo:hi] = 0.0

    class NumbersOnly(LogitsProcessor):
        def __call__(self, input_ids, scores):
            return scores + allowed

    def hf_generate():
        with torch.no_grad():
            out = hf.generate(ids, attention_mask=torch.ones_like(ids), max_new_tokens=n, min_new_tokens=n,
                              do_sample=False, use_cache=True, logits_processor=LogitsProcessorList([NumbersOnly()]))
        assert out.shape[1] == T + n
        return out

    def ours():
        assert len(ours_decode(net, ids, n, lo, hi)) == n

    def infer():
        pol.infer(obs, demos)

    times = {"ours": [], "hf": [], "policy_infer": []}
    for f in (ours, hf_generate, infer):  # warm-up
        f()
    for _ in range(args.reps):
        for name, f in (("ours", ours), ("hf", hf_generate), ("policy_infer", infer)):
            t = time.perf_counter()
            f()
            times[name].append(time.perf_counter() - t)
    med = {k: statistics.median(v) for k, v in times.items()}
    best = {k: min(v) for k, v in times.items()}
    p_ours = sum(p.numel() for p in net.parameters())
    p_hf = sum(p.numel() for p in hf.parameters())
    result = {
        "prompt_tokens": T, "generated_tokens": n, "demos": args.demos, "threads": args.threads, "reps": args.reps,
        "model": {"n_layer": cfg.n_layer, "n_head": cfg.n_head, "n_embd": cfg.n_embd, "vocab": len(pol.vocab),
                  "block_size": cfg.block_size, "params_ours_decoder": p_ours, "params_hf": p_hf},
        "ours_chunk_s": med["ours"], "hf_generate_chunk_s": med["hf"],
        "ours_tokens_per_s": n / med["ours"], "hf_tokens_per_s": n / med["hf"],
        "speedup_vs_hf": med["hf"] / med["ours"], "speedup_vs_hf_min": best["hf"] / best["ours"],
        "ours_chunk_min_s": best["ours"], "hf_generate_chunk_min_s": best["hf"], "target_speedup": 2.0,
        "policy_infer_chunk_s": med["policy_infer"], "policy_infer_params": pol.model.num_params(),
        "times_s": times, "peer": "transformers GPT2LMHeadModel.generate (use_cache, greedy, numbers-only "
                                   "LogitsProcessor), same width/depth/heads/vocab/positions, random init",
    }
    import transformers

    result["versions"] = {"torch": torch.__version__, "transformers": transformers.__version__}
    write_result(args.out, result)
    print(f"prompt {T} tokens, chunk {n} tokens, {args.threads} thread(s), median of {args.reps}")
    print(f"  ours (KV cache)      {med['ours'] * 1e3:7.1f} ms/chunk  {n / med['ours']:7.0f} tok/s")
    print(f"  HF generate          {med['hf'] * 1e3:7.1f} ms/chunk  {n / med['hf']:7.0f} tok/s")
    print(f"  speed-up             {med['hf'] / med['ours']:.2f}x median, {best['hf'] / best['ours']:.2f}x best-of "
          f"(target >= 2x)")
    print(f"  policy.infer (tower + prompt + decode) {med['policy_infer'] * 1e3:.1f} ms/chunk")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

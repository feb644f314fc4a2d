"""The text-action policy backed by Hugging Face ``transformers`` ``Qwen3VLForConditionalGeneration``.

Same contract as ``TextActionPolicy`` (``reset()``, ``infer(observation, demos) -> dict`` with ``actions`` (k, 14)
in joint units, ``text``, ``confidence``), same prompt (``prompt.PromptBuilder``), same codec, same Target Action
Masking (``masking.mask_targets``), same grammar-constrained greedy decoding and confidence (``decoding``):

    backend = QwenBackendConfig(path="/models/Qwen3-VL-4B-Instruct", dtype="bfloat16", device="cuda")
    policy = QwenTextActionPolicy.from_base(backend, PolicyConfig(), stats, instructions)  # base weights + our tokens
    batch = policy.encode_batch(make_batch(queries, pool, provider, idx, 3, policy.builder, policy.cfg, rng))
    policy.training_step(batch, optimizer, rng)                                            # one TAM step
    policy.save("runs/qwen/checkpoint")
    policy = QwenTextActionPolicy.from_checkpoint(QwenBackendConfig(path="runs/qwen/checkpoint", device="cuda"))
    out = policy.infer(observation, demos)

Tokens, images: ``qwen_tokens`` (the tokenizer mapping, a tiny config, Qwen3-VL's image processor). Decoding:
``qwen_decoding`` (numbers-only greedy decoding against the model's KV cache). Reading a local model directory:
``qwen_loading``.

``transformers`` is an optional extra (``pip install -e .[qwen]``); it is imported only when this backend is used.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
import torch
from torch.nn import functional as F

from models.policy import checkpoint as ckpt
from models.policy.configuration_policy import PolicyConfig
from models.policy.configuration_qwen import QwenBackendConfig
from models.policy.masking import IGNORE, mask_targets
from models.policy.policy import chunk_result, query_window, window_from_demo
from models.policy.prompt import Prompt, PromptBuilder, PromptVocab
from models.policy.qwen_decoding import generate_numbers_hf
from models.policy.qwen_loading import (base_normalisation, init_new_rows, load_model, local_dir, read_hf_config,
                                        torch_dtype, verify_weights)
from models.policy.qwen_tokens import (IMAGE_PAD, VISION_END, VISION_START, build_tokenizer, make_image_processor,
                                       require_transformers, tiny_config, token_map)
from models.normalization import NormStats
from models.text_actions import TextActionCodec

FORMAT = "icivla-qwen3vl-text-action-policy"
VERSION = 1
META = "icivla_policy.json"


# ---------------------------------------------------------------------------------------------- batches
@dataclass
class QwenBatch:
    """Model inputs of B prompts (CPU tensors) and where each prompt's target action tokens are."""

    input_ids: torch.Tensor  # (B, T) right-padded
    attention_mask: torch.Tensor  # (B, T) 1 = real token
    mm_token_type_ids: torch.Tensor  # (B, T) 1 = image token
    pixel_values: torch.Tensor  # (n_patches_total, C * temporal_patch * patch²)
    image_grid_thw: torch.Tensor  # (n_images, 3), images sample-major, then window, then camera
    target_start: list[int]
    n_targets: list[int]

    def model_inputs(self, input_ids: torch.Tensor | None = None, device=None) -> dict:
        d = {"input_ids": self.input_ids if input_ids is None else input_ids, "attention_mask": self.attention_mask,
             "mm_token_type_ids": self.mm_token_type_ids, "pixel_values": self.pixel_values,
             "image_grid_thw": self.image_grid_thw}
        return {k: v.to(device) for k, v in d.items()}


# ---------------------------------------------------------------------------------------------- the policy
class QwenTextActionPolicy:
    """``TextActionPolicy``'s contract over a ``Qwen3VLForConditionalGeneration``."""

    def __init__(self, model, tokenizer, image_processor, cfg: PolicyConfig, vocab: PromptVocab, stats: NormStats,
                 backend: QwenBackendConfig | None = None):
        self.backend = backend or QwenBackendConfig()
        if self.backend.threads:
            torch.set_num_threads(self.backend.threads)
        self.device = self.backend.device
        self.model = model.to(self.device).eval()
        self.tokenizer, self.image_processor = tokenizer, image_processor
        self.cfg, self.vocab, self.stats = cfg, vocab, stats
        self.codec = TextActionCodec(cfg.text, stats)
        hc = model.config
        self.max_positions = hc.text_config.max_position_embeddings
        # one <img> slot per camera image; each slot is expanded to that camera's vision tokens
        self.builder = PromptBuilder(vocab, self.codec, len(cfg.cameras), self.max_positions, cfg.max_context)
        self.map = token_map(vocab, tokenizer)
        if len(tokenizer) > hc.text_config.vocab_size:
            raise ValueError(f"tokenizer has {len(tokenizer)} tokens, the model's embedding "
                             f"{hc.text_config.vocab_size}")
        for name, tok in (("image_token_id", IMAGE_PAD), ("vision_start_token_id", VISION_START),
                          ("vision_end_token_id", VISION_END)):
            if tokenizer.convert_tokens_to_ids(tok) != getattr(hc, name):
                raise ValueError(f"tokenizer id of {tok} ({tokenizer.convert_tokens_to_ids(tok)}) is not the "
                                 f"model's {name} ({getattr(hc, name)})")
        self.number_ids = torch.tensor([self.map[vocab.number_offset + lvl][0] for lvl in range(cfg.text.bins)])
        self.mask_id, self.pad_id = self.map[vocab.mask_id][0], self.map[vocab.pad_id][0]
        merge = hc.vision_config.spatial_merge_size
        self.image_tokens = {c: image_processor.get_number_of_image_patches(h, w, {}) // merge ** 2
                             for c, (w, h) in cfg.image_sizes.items()}
        self.n_numbers = cfg.text.numbers_per_chunk
        self.steps = 0

    # ------------------------------------------------------------------ construction
    @classmethod
    def create(cls, cfg: PolicyConfig, stats: NormStats, instructions, seed: int = 0,
               backend: QwenBackendConfig | None = None, **arch) -> "QwenTextActionPolicy":
        """A randomly initialised tiny Qwen3-VL (``tiny_config(**arch)``) with our offline tokenizer."""
        hf = require_transformers()
        backend = backend or QwenBackendConfig()
        vocab = PromptVocab.from_instructions(cfg.text, instructions)
        tokenizer = build_tokenizer(vocab)
        config = tiny_config(tokenizer, **arch)
        torch.manual_seed(seed)
        model = hf.Qwen3VLForConditionalGeneration(config).to(torch_dtype(backend.dtype))
        return cls(model, tokenizer, make_image_processor(config.vision_config, cfg.image_sizes), cfg, vocab, stats,
                   backend)

    @classmethod
    def from_base(cls, backend: QwenBackendConfig, cfg: PolicyConfig, stats: NormStats,
                  instructions) -> "QwenTextActionPolicy":
        """A base Qwen3-VL checkpoint (e.g. Qwen3-VL-4B-Instruct, a local directory) as the start of fine-tuning:
        its tokenizer gains our number/marker tokens, its image processor gets our pixel bounds. The new tokens'
        input and output embedding rows start at the mean of the tokenizer's old rows, also where they land in
        the padding rows a checkpoint keeps beyond its tokenizer (Qwen3-VL: 151,936 rows for ~151.7k tokens)."""
        path = local_dir(backend)
        hf = require_transformers()
        config = read_hf_config(path)
        try:
            tokenizer = hf.AutoTokenizer.from_pretrained(path, local_files_only=True)
        except Exception as e:  # noqa: BLE001 - transformers raises many kinds on a bad tokenizer
            raise ckpt.CheckpointError(f"{path}: cannot load its tokenizer ({type(e).__name__}: {e})") from None
        vocab = PromptVocab.from_instructions(cfg.text, instructions)
        n_before = len(tokenizer)
        token_map(vocab, tokenizer, add_missing=True)
        model = load_model(path, backend, config)
        if len(tokenizer) > model.config.text_config.vocab_size:
            model.resize_token_embeddings(len(tokenizer), mean_resizing=False)
        init_new_rows(model, n_before, len(tokenizer))
        return cls(model, tokenizer, make_image_processor(config.vision_config, cfg.image_sizes,
                                                          base_normalisation(path)), cfg, vocab, stats, backend)

    @classmethod
    def from_checkpoint(cls, backend: QwenBackendConfig | str) -> "QwenTextActionPolicy":
        """A policy this backend saved. Missing, corrupt or mismatched files raise ``CheckpointError``."""
        if not isinstance(backend, QwenBackendConfig):
            backend = QwenBackendConfig(path=backend)
        path = local_dir(backend)
        hf = require_transformers()
        f = path / META
        if not f.is_file():
            raise ckpt.CheckpointError(f"{f}: missing (not a saved Qwen3-VL text-action policy; a base Qwen3-VL "
                                       "checkpoint is opened with QwenTextActionPolicy.from_base)")
        try:
            meta = json.loads(f.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise ckpt.CheckpointError(f"{f}: corrupt JSON ({e})") from None
        if not isinstance(meta, dict) or meta.get("format") != FORMAT or meta.get("version") != VERSION:
            raise ckpt.CheckpointError(f"{f}: not a {FORMAT} v{VERSION} checkpoint")
        try:
            cfg = PolicyConfig.from_dict(meta["policy_config"])
            vocab = PromptVocab(cfg.text, meta["vocab_words"])
            stats = NormStats.from_json(meta["norm_stats"])
        except (KeyError, TypeError, ValueError) as e:
            raise ckpt.CheckpointError(f"{f}: invalid policy config ({type(e).__name__}: {e})") from None
        if backend.verify_weights:
            verify_weights(path, meta.get("weights_sha256") or {}, META)
        config = read_hf_config(path)
        try:
            tokenizer = hf.AutoTokenizer.from_pretrained(path, local_files_only=True)
            image_processor = hf.AutoImageProcessor.from_pretrained(path, local_files_only=True, backend="pil")
        except Exception as e:  # noqa: BLE001
            raise ckpt.CheckpointError(f"{path}: cannot load its tokenizer or image processor "
                                       f"({type(e).__name__}: {e})") from None
        if len(tokenizer) != meta.get("tokenizer_size"):
            raise ckpt.CheckpointError(f"{path}: tokenizer has {len(tokenizer)} tokens, {META} says "
                                       f"{meta.get('tokenizer_size')}")
        model = load_model(path, backend, config)
        try:
            return cls(model, tokenizer, image_processor, cfg, vocab, stats, backend)
        except ValueError as e:
            raise ckpt.CheckpointError(f"{path}: tokenizer, vocabulary and model do not fit ({e})") from None

    def save(self, path, prov: dict | None = None) -> Path:
        """Hugging Face files (config, safetensors, tokenizer, image processor) + ``icivla_policy.json`` +
        ``provenance.json``, written beside ``path`` and renamed into place."""
        path = Path(path)
        tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
        self.model.save_pretrained(tmp)
        self.tokenizer.save_pretrained(tmp)
        self.image_processor.save_pretrained(tmp)
        meta = {"format": FORMAT, "version": VERSION, "policy_config": self.cfg.to_dict(),
                "vocab_words": self.vocab.word_list, "norm_stats": self.stats.to_json(),
                "tokenizer_size": len(self.tokenizer),
                "weights_sha256": {f.name: ckpt._sha256(f) for f in sorted(tmp.glob("*.safetensors"))},
                "n_params": int(sum(p.numel() for p in self.model.parameters()))}
        (tmp / META).write_text(json.dumps(meta, indent=1) + "\n")
        (tmp / ckpt.PROVENANCE).write_text(json.dumps(prov or ckpt.provenance(), indent=1, default=float) + "\n")
        old = path.with_name(f".{path.name}.old-{os.getpid()}")
        if path.exists():
            path.rename(old)
        tmp.rename(path)
        shutil.rmtree(old, ignore_errors=True)
        return path

    # ------------------------------------------------------------------ prompts → model inputs
    def _expand(self, ids: np.ndarray, target_start: int) -> tuple[list[int], list[int], int]:
        """Our prompt ids → (model ids, mm_token_type_ids, new target_start)."""
        hc = self.model.config
        img, cams = self.vocab.img_id, self.cfg.cameras
        out, mm, slot, new_start = [], [], 0, None
        for pos, t in enumerate(ids.tolist()):
            if pos == target_start:
                new_start = len(out)
            if t == img:
                n = self.image_tokens[cams[slot % len(cams)]]
                out += [hc.vision_start_token_id] + [hc.image_token_id] * n + [hc.vision_end_token_id]
                mm += [0] + [1] * n + [0]
                slot += 1
            else:
                piece = self.map[t]
                out += piece
                mm += [0] * len(piece)
        return out, mm, len(out) if new_start is None else new_start

    def encode(self, ids_list, target_starts, n_targets, images_list, extra: int = 0) -> QwenBatch:
        """B prompts (our ids, target start, images in slot order as (h, w, 3) uint8) → a padded ``QwenBatch``.
        ``extra``: tokens still to be generated (the length check)."""
        rows, mms, starts = [], [], []
        for ids, ts in zip(ids_list, target_starts):
            r, m, s = self._expand(np.asarray(ids), ts)
            if len(r) + extra > self.max_positions:
                raise ValueError(f"prompt of {len(r) + extra} tokens exceeds the model's "
                                 f"{self.max_positions} positions; use fewer demos")
            rows.append(r), mms.append(m), starts.append(s)
        T = max(map(len, rows))
        B = len(rows)
        input_ids = torch.full((B, T), self.pad_id, dtype=torch.long)
        attn = torch.zeros(B, T, dtype=torch.long)
        mm_t = torch.zeros(B, T, dtype=torch.long)
        for b, (r, m) in enumerate(zip(rows, mms)):
            input_ids[b, : len(r)] = torch.tensor(r)
            attn[b, : len(r)] = 1
            mm_t[b, : len(m)] = torch.tensor(m)
        images = [im for ims in images_list for im in ims]
        px = self.image_processor(images=images, return_tensors="pt", input_data_format="channels_last")
        return QwenBatch(input_ids, attn, mm_t, px["pixel_values"], px["image_grid_thw"], starts, list(n_targets))

    def encode_prompts(self, prompts: Sequence[Prompt], extra: int = 0) -> QwenBatch:
        return self.encode([p.ids for p in prompts], [p.target_start for p in prompts],
                           [p.n_targets for p in prompts],
                           [[w.images[c] for w in p.windows for c in self.cfg.cameras] for p in prompts], extra)

    def encode_batch(self, batch) -> QwenBatch:
        """A ``batching.Batch`` (``make_batch`` with ``self.builder``) → a ``QwenBatch``."""
        B = batch.ids.shape[0]
        ims = []
        for b in range(B):
            W = batch.images[self.cfg.cameras[0]].shape[1]
            ims.append([batch.images[c][b, w].permute(1, 2, 0).numpy() for w in range(W) for c in self.cfg.cameras])
        lens = [s + n for s, n in zip(batch.target_start, batch.n_targets)]
        return self.encode([batch.ids[b, : lens[b]].numpy() for b in range(B)], batch.target_start, batch.n_targets,
                           ims)

    # ------------------------------------------------------------------ training
    def forward(self, batch: QwenBatch, input_ids: torch.Tensor | None = None, targets: torch.Tensor | None = None,
                all_logits: bool = True):
        """(logits, loss): loss = mean cross-entropy (float32) of logits[t] against targets[t] != IGNORE.

        ``all_logits=False`` applies the output head only at the positions that carry a loss and returns those
        rows (n, V): with Qwen's ~152k-token vocabulary the full (B, T, V) logits are gigabytes."""
        inputs = batch.model_inputs(input_ids, self.device)
        if all_logits or targets is None:
            logits = self.model(**inputs, use_cache=False).logits
            flat, tgt = logits.reshape(-1, logits.size(-1)), None if targets is None else targets.reshape(-1)
        else:
            hidden = self.model.model(**inputs, use_cache=False).last_hidden_state  # (B, T, H)
            keep = targets.to(self.device) != IGNORE
            logits = flat = self.model.lm_head(hidden[keep])  # (n, V)
            tgt = targets.to(self.device)[keep]
        loss = None
        if targets is not None:
            loss = F.cross_entropy(flat.float(), tgt.to(self.device), ignore_index=IGNORE)
        return logits, loss

    def mask(self, batch: QwenBatch, rng: np.random.Generator | None):
        """Target Action Masking on the model's ids (``masking.mask_targets``): (inputs, targets, masked)."""
        return mask_targets(batch.input_ids, batch.target_start, batch.n_targets, self.mask_id,
                            rng if self.cfg.mask_targets else None, self.cfg.mask_ratio_max, self.cfg.p_unmasked)

    def training_step(self, batch: QwenBatch, optimizer: torch.optim.Optimizer, rng: np.random.Generator | None,
                      grad_clip: float = 1.0) -> dict:
        """One optimisation step with Target Action Masking; returns the loss and how many targets were masked."""
        self.model.train()
        inputs, targets, masked = self.mask(batch, rng)
        _, loss = self.forward(batch, inputs, targets, all_logits=False)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if grad_clip:
            torch.nn.utils.clip_grad_norm_(self.model.parameters(), grad_clip)
        optimizer.step()
        self.model.eval()
        return {"loss": loss.item(), "n_masked": int(masked.sum()), "n_loss": int((targets != IGNORE).sum())}

    # ------------------------------------------------------------------ the contract
    def reset(self) -> None:
        """Start a new episode (no state is kept between chunks besides a step counter)."""
        self.steps = 0

    def prompt_inputs(self, observation: Mapping, demos: Sequence = ()) -> QwenBatch:
        q = query_window(observation, self.cfg)
        windows = [window_from_demo(d, self.cfg) for d in demos]
        prompt = self.builder.build(str(observation["instruction"]), q, windows, with_target=False)
        return self.encode_prompts([prompt], extra=self.n_numbers)

    def infer(self, observation: Mapping, demos: Sequence = ()) -> dict:
        t0 = time.perf_counter()
        batch = self.prompt_inputs(observation, demos)
        inputs = batch.model_inputs(device=self.device)
        inputs.pop("attention_mask")  # batch 1, no padding: the model's causal mask alone
        out = generate_numbers_hf(self.model, inputs, self.n_numbers, self.number_ids)
        result = chunk_result(self.codec, out, len(demos), int(batch.input_ids.shape[1]), t0)
        self.steps += 1
        return result


__all__ = ["FORMAT", "META", "QwenBatch", "QwenTextActionPolicy"]

"""A decoder-only transformer in the style of nanoGPT's ``model.py``, read top-down: pre-norm
blocks (``CausalSelfAttention``, ``MLP``, ``Block``), then ``Transformer``, plus a preallocated ``KVCache`` for decoding.

    net = Transformer(vocab_size=V, block_size=1024, n_layer=4, n_head=4, n_embd=128)
    logits, loss = net(idx, targets=targets)                  # training: (B, T, V), mean CE over targets != -1
    cache = net.new_cache(batch=1)
    logits, _ = net(idx, cache=cache)                         # prefill: fills cache[0:T], returns (B, T, V)
    logits, _ = net(next_id[:, None], cache=cache)            # one step: attends to everything cached so far

``embeds`` lets a caller put its own vectors at chosen positions (the image tower's visual tokens at ``<img>``
placeholders): ``net(idx, embeds=(mask, values))`` replaces the token embedding wherever ``mask`` is True.
"""

from __future__ import annotations

import math

import torch
import torch.nn as nn
from torch.nn import functional as F


class KVCache:
    """Keys and values of every layer for up to ``block_size`` positions, allocated once.

    ``k[l]``, ``v[l]``: (B, n_head, block_size, head_dim); ``pos``: positions filled so far; ``offset``: what is
    added to a slot's index to get its position embedding (set by the prefill, kept while decoding)."""

    def __init__(self, n_layer: int, batch: int, n_head: int, block_size: int, head_dim: int,
                 dtype=torch.float32, device=None):
        shape = (n_layer, batch, n_head, block_size, head_dim)
        self.k = torch.zeros(shape, dtype=dtype, device=device)
        self.v = torch.zeros(shape, dtype=dtype, device=device)
        self.pos = 0
        self.offset = None
        self.block_size = block_size

    def reset(self) -> None:
        self.pos = 0
        self.offset = None


class CausalSelfAttention(nn.Module):
    def __init__(self, n_embd: int, n_head: int, dropout: float):
        super().__init__()
        self.c_attn = nn.Linear(n_embd, 3 * n_embd)  # q, k, v for all heads in one matmul
        self.c_proj = nn.Linear(n_embd, n_embd)
        self.n_head, self.n_embd, self.dropout = n_head, n_embd, dropout
        self.resid_dropout = nn.Dropout(dropout)

    def forward(self, x, cache: KVCache | None = None, layer: int = 0):
        B, T, C = x.size()
        q, k, v = self.c_attn(x).split(self.n_embd, dim=2)
        q, k, v = (t.view(B, T, self.n_head, C // self.n_head).transpose(1, 2) for t in (q, k, v))  # (B, nh, T, hs)
        if cache is None:
            y = F.scaled_dot_product_attention(q, k, v, dropout_p=self.dropout if self.training else 0.0,
                                               is_causal=True)
        else:
            p = cache.pos
            cache.k[layer, :B, :, p:p + T] = k
            cache.v[layer, :B, :, p:p + T] = v
            k_all, v_all = cache.k[layer, :B, :, :p + T], cache.v[layer, :B, :, :p + T]
            if T == 1:  # one new token sees every cached position; plain matmuls beat the fused kernel here
                att = (q @ k_all.transpose(-2, -1)) * (1.0 / math.sqrt(k.size(-1)))
                y = F.softmax(att, dim=-1) @ v_all
            else:  # a chunk after p cached tokens: causal within the chunk, full view of the past
                mask = torch.ones(T, p + T, dtype=torch.bool, device=x.device).tril(diagonal=p)
                y = F.scaled_dot_product_attention(q, k_all, v_all, attn_mask=mask)
        y = y.transpose(1, 2).contiguous().view(B, T, C)
        return self.resid_dropout(self.c_proj(y))


class MLP(nn.Module):
    def __init__(self, n_embd: int, dropout: float):
        super().__init__()
        self.c_fc = nn.Linear(n_embd, 4 * n_embd)
        self.c_proj = nn.Linear(4 * n_embd, n_embd)
        self.dropout = nn.Dropout(dropout)

    def forward(self, x):
        return self.dropout(self.c_proj(F.gelu(self.c_fc(x), approximate="tanh")))  # GPT-2's gelu


class Block(nn.Module):
    def __init__(self, n_embd: int, n_head: int, dropout: float):
        super().__init__()
        self.ln_1 = nn.LayerNorm(n_embd)
        self.attn = CausalSelfAttention(n_embd, n_head, dropout)
        self.ln_2 = nn.LayerNorm(n_embd)
        self.mlp = MLP(n_embd, dropout)

    def forward(self, x, cache=None, layer=0):
        x = x + self.attn(self.ln_1(x), cache, layer)
        return x + self.mlp(self.ln_2(x))


class Transformer(nn.Module):
    """GPT-2-shaped decoder: token + learned position embeddings, ``n_layer`` pre-norm blocks, tied output head."""

    def __init__(self, vocab_size: int, block_size: int, n_layer: int, n_head: int, n_embd: int,
                 dropout: float = 0.0):
        super().__init__()
        self.vocab_size, self.block_size = vocab_size, block_size
        self.n_layer, self.n_head, self.n_embd = n_layer, n_head, n_embd
        self.wte = nn.Embedding(vocab_size, n_embd)
        self.wpe = nn.Embedding(block_size, n_embd)
        self.drop = nn.Dropout(dropout)
        self.h = nn.ModuleList([Block(n_embd, n_head, dropout) for _ in range(n_layer)])
        self.ln_f = nn.LayerNorm(n_embd)
        self.lm_head = nn.Linear(n_embd, vocab_size, bias=False)
        self.lm_head.weight = self.wte.weight  # weight tying (https://paperswithcode.com/method/weight-tying)
        self.number_start, self.number_proj = None, None  # see add_number_values
        self.apply(self._init_weights)
        for name, p in self.named_parameters():  # GPT-2's scaled init of the residual projections
            if name.endswith("c_proj.weight"):
                nn.init.normal_(p, mean=0.0, std=0.02 / math.sqrt(2 * n_layer))

    @staticmethod
    def _init_weights(module):
        if isinstance(module, nn.Linear):
            nn.init.normal_(module.weight, mean=0.0, std=0.02)
            if module.bias is not None:
                nn.init.zeros_(module.bias)
        elif isinstance(module, nn.Embedding):
            nn.init.normal_(module.weight, mean=0.0, std=0.02)

    def add_number_values(self, start: int, features: torch.Tensor) -> None:
        """Make the tokens ``start .. start + len(features) - 1`` know their value: their embedding (input and,
        tied, output) becomes the free vector plus a learned linear map of fixed ``features`` (N, F) of the value."""
        self.number_start = int(start)
        self.register_buffer("number_features", features.float(), persistent=False)
        self.number_proj = nn.Linear(features.shape[1], self.n_embd, bias=False)
        nn.init.normal_(self.number_proj.weight, mean=0.0, std=0.02 / math.sqrt(features.shape[1]))

    def embedding_matrix(self) -> torch.Tensor:
        """(V, C): the token embeddings, which are also the output head's weights."""
        w = self.wte.weight
        if self.number_proj is None:
            return w
        a, b = self.number_start, self.number_start + self.number_features.shape[0]
        return torch.cat([w[:a], w[a:b] + self.number_proj(self.number_features), w[b:]])

    def new_cache(self, batch: int = 1) -> KVCache:
        p = next(self.parameters())
        return KVCache(self.n_layer, batch, self.n_head, self.block_size, self.n_embd // self.n_head,
                       dtype=p.dtype, device=p.device)

    def forward(self, idx, targets=None, embeds=None, cache: KVCache | None = None, last_only: bool = False,
                pos_offset: torch.Tensor | None = None):
        """idx (B, T) token ids; targets (B, T) next-token ids, -1 = no loss; embeds (mask (B, T) bool,
        values (n_true, C)) replaces token embeddings; cache: decode incrementally from ``cache.pos``;
        last_only: logits of the last position only (decoding); pos_offset (B,) int: token t of sample b takes
        position embedding t + pos_offset[b] (clamped to the block; kept in ``cache`` for the decode steps).
        Returns (logits, loss)."""
        B, T = idx.size()
        start = cache.pos if cache is not None else 0
        if start + T > self.block_size:
            raise ValueError(f"sequence of {start + T} tokens is longer than block_size {self.block_size}")
        table = self.embedding_matrix()
        x = F.embedding(idx, table)  # (B, T, C)
        if embeds is not None:
            mask, values = embeds
            x = x.masked_scatter(mask.unsqueeze(-1), values.to(x.dtype))
        pos = torch.arange(start, start + T, device=idx.device)
        if cache is not None:
            if pos_offset is not None:
                cache.offset = pos_offset
            pos_offset = cache.offset
        if pos_offset is not None:
            pos = (pos[None] + torch.as_tensor(pos_offset, device=idx.device).view(-1, 1)).clamp(0, self.block_size - 1)
        x = self.drop(x + self.wpe(pos))
        for layer, block in enumerate(self.h):
            x = block(x, cache, layer)
        if cache is not None:
            cache.pos += T
        x = self.ln_f(x)
        if last_only:
            x = x[:, -1:]
        logits = F.linear(x, table)  # (B, T, V): the tied head (lm_head.weight is wte.weight)
        loss = None
        if targets is not None:
            loss = F.cross_entropy(logits.view(-1, logits.size(-1)), targets.reshape(-1), ignore_index=-1)
        return logits, loss


__all__ = ["Block", "CausalSelfAttention", "KVCache", "MLP", "Transformer"]

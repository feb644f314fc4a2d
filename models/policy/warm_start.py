"""Warm start: a training run that begins from another run's policy checkpoint (``TrainConfig.init_from``).

    policy = warm_start("runs/no-context/checkpoint", cfg, train_cache.instructions())
    policy.vocab.word_list          # the checkpoint's words + the words of the new run's instructions

The run keeps the checkpoint's weights and statistics and gets a fresh optimizer and schedule (``train.train``):
what a pretrained VLM is to the paper's fine-tuning, e.g. the full variant fine-tuned from a no-context run,
compared with the no-context run trained on for the same steps. A run on instructions with words the checkpoint
never read (a policy trained on one task family, fine-tuned on seven) grows the vocabulary (``grow_vocabulary``):
every token the checkpoint had keeps its embedding, each new word starts at the mean of the checkpoint's word
embeddings plus a little seeded noise, so the new run reads them as words, not as ``<unk>``.
"""

from __future__ import annotations

from dataclasses import replace

import torch

from models.policy.configuration_policy import PolicyConfig
from models.policy.modeling_policy import TextActionVLM
from models.policy.policy import TextActionPolicy
from models.policy.prompt import PromptVocab


def warm_start(path, cfg: PolicyConfig, instructions, seed: int = 0) -> TextActionPolicy:
    """The policy of checkpoint ``path``, to be trained on (``TrainConfig.init_from``). Its PolicyConfig must equal
    ``cfg`` except for masking (which the variant sets) and ``action_reference`` (a fine-tune may start writing
    residuals to its nearest demo: the training run then fits their bounds); mismatches raise ValueError. Words of
    ``instructions`` the checkpoint's vocabulary lacks are added (``grow_vocabulary``, initialised with ``seed``);
    ``policy.added_words`` lists them."""
    policy = TextActionPolicy.from_checkpoint(path)
    same = {"mask_targets": True, "action_reference": "none"}  # a fine-tune may switch these (the variant's choice)
    mine, theirs = replace(cfg, **same).to_dict(), replace(policy.cfg, **same).to_dict()
    diff = sorted(k for k in mine if mine[k] != theirs[k])
    if diff:
        raise ValueError(f"init_from {path}: its policy config differs from this run's in {diff} "
                         f"(checkpoint: {[theirs[k] for k in diff]}, run: {[mine[k] for k in diff]})")
    policy.cfg = cfg
    added = policy.vocab.unknown_words(instructions)
    if added:
        policy = grow_vocabulary(policy, added, seed)
    policy.added_words = added
    return policy


def grow_vocabulary(policy: TextActionPolicy, new_words, seed: int = 0) -> TextActionPolicy:
    """``policy`` with ``new_words`` in its vocabulary. Every other token keeps its embedding (and, tied, its
    output row); each new word's row = the mean of the existing word rows + N(0, 0.02) noise drawn with ``seed``.
    The specials, numbers and markers precede the words, so their ids (the action grammar) do not move."""
    old = policy.vocab
    fresh = sorted(set(new_words) - set(old.ids))
    if not fresh:
        return policy
    cfg = policy.cfg
    vocab = PromptVocab(cfg.text, [*old.word_list, *fresh], old.last_id is not None)
    if (vocab.img_id, vocab.number_offset) != (old.img_id, old.number_offset):
        raise AssertionError("growing the vocabulary moved the image or number tokens")
    model = TextActionVLM(cfg, len(vocab), vocab.img_id, vocab.number_offset)
    state = policy.model.state_dict()
    w_old = state["transformer.wte.weight"]
    word_rows = torch.tensor([old.ids[w] for w in old.word_list], dtype=torch.long)
    base = w_old[word_rows].mean(0) if len(word_rows) else torch.zeros(w_old.shape[1])
    g = torch.Generator().manual_seed(seed)
    w_new = base.expand(len(vocab), -1).clone() + 0.02 * torch.randn(len(vocab), w_old.shape[1], generator=g)
    for tok, i in vocab.ids.items():
        if tok in old.ids:
            w_new[i] = w_old[old.ids[tok]]
    state = {**state, "transformer.wte.weight": w_new, "transformer.lm_head.weight": w_new}
    model.load_state_dict(state)
    return TextActionPolicy(model, cfg, vocab, policy.stats)


__all__ = ["grow_vocabulary", "warm_start"]

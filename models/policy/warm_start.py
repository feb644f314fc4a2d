"""Warm start: a training run that begins from another run's policy checkpoint (``TrainConfig.init_from``).

    policy = warm_start("runs/no-context/checkpoint", cfg, train_cache.instructions())

The run keeps the checkpoint's weights, vocabulary and statistics and gets a fresh optimizer and schedule
(``train.train``): what a pretrained VLM is to the paper's fine-tuning, e.g. the full variant fine-tuned from a
no-context run, compared with the no-context run trained on for the same steps.
"""

from __future__ import annotations

from dataclasses import replace

from models.policy.configuration_policy import PolicyConfig
from models.policy.policy import TextActionPolicy


def warm_start(path, cfg: PolicyConfig, instructions) -> TextActionPolicy:
    """The policy of checkpoint ``path``, to be trained on (``TrainConfig.init_from``). Its PolicyConfig must equal
    ``cfg`` except for masking (which the variant sets) and ``action_reference`` (a fine-tune may start writing
    residuals to its nearest demo: the training run then fits their bounds), and its vocabulary must hold every word of
    ``instructions`` — a word it lacks would be read as [UNK] for the whole run. Mismatches raise ValueError."""
    policy = TextActionPolicy.from_checkpoint(path)
    same = {"mask_targets": True, "action_reference": "none"}  # a fine-tune may switch these (the variant's choice)
    mine, theirs = replace(cfg, **same).to_dict(), replace(policy.cfg, **same).to_dict()
    diff = sorted(k for k in mine if mine[k] != theirs[k])
    if diff:
        raise ValueError(f"init_from {path}: its policy config differs from this run's in {diff} "
                         f"(checkpoint: {[theirs[k] for k in diff]}, run: {[mine[k] for k in diff]})")
    unknown = policy.vocab.unknown_words(instructions)
    if unknown:
        raise ValueError(f"init_from {path}: its vocabulary lacks the words {unknown[:10]} of this run's instructions")
    policy.cfg = cfg
    return policy


__all__ = ["warm_start"]

"""The weights of every learned part an adaptation run uses, and their SHA-256: the experiment may change only the
library, never a byte of a weights file.

    files = weights_files(eval_spec)          # {"policy": ".../model.safetensors", "retriever": ..., "detector": ...}
    before = weights_hashes(files)
    ...
    check_unchanged(before, files, "while adapting")   # AdaptationError naming what changed
"""

from __future__ import annotations

import hashlib
from pathlib import Path

from backend.runtime.rollout.adapt_demos import AdaptationError
from backend.runtime.rollout.evaluate import EvalSpec, trained_retriever


def sha256_file(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def weights_files(spec: EvalSpec) -> dict[str, str]:
    """The weights file of every learned part ``spec`` runs: policy, retriever (if any), completion detector."""
    from models.policy.checkpoint import WEIGHTS as POLICY_WEIGHTS
    from models.policy.retriever_contexts import resolve_checkpoint
    from models.retriever.checkpoint import WEIGHTS as RETRIEVER_WEIGHTS

    out = {}
    ck = spec.checkpoint_dir
    if ck is not None:
        out["policy"] = str(ck / POLICY_WEIGHTS)
        retriever = spec.retriever or trained_retriever(ck)
        if retriever:
            out["retriever"] = str(resolve_checkpoint(retriever) / RETRIEVER_WEIGHTS)
    if spec.rollout.tracker_checkpoint:
        out["detector"] = str(spec.rollout.tracker_checkpoint)
    return out


def weights_hashes(files: dict[str, str]) -> dict[str, str]:
    missing = [p for p in files.values() if not Path(p).is_file()]
    if missing:
        raise FileNotFoundError(f"weights file not found: {missing[0]}")
    return {k: sha256_file(p) for k, p in files.items()}


def check_unchanged(before: dict, files: dict, when: str) -> dict:
    after = weights_hashes(files)
    changed = [k for k in before if after.get(k) != before[k]]
    if changed:
        raise AdaptationError(f"weights changed {when}: {', '.join(f'{k} ({files[k]})' for k in changed)} — "
                              f"adaptation must not touch them (before {before}, after {after})")
    return after


__all__ = ["check_unchanged", "sha256_file", "weights_files", "weights_hashes"]

"""Policy checkpoints: a directory with the weights as safetensors, the config as JSON and the provenance.

    <dir>/model.safetensors   weights (the tied output head is stored once, as the token embedding)
    <dir>/config.json         format + PolicyConfig + vocabulary words + NormStats + sha256 of the weights
    <dir>/provenance.json     command, commit, data, seeds, metrics, date
    <dir>/train_state.pt      (optional) optimizer, scheduler step, RNG states: what ``train`` resumes from

A directory is written beside its target and renamed into place, so a reader never sees half a checkpoint.
Anything wrong on load — missing file, unreadable JSON, weights that do not hash to what the config says (corrupt),
tensors that do not fit the config (mismatched) — raises ``CheckpointError`` naming the file and the problem.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import torch

FORMAT = "icivla-text-action-policy"
VERSION = 1
WEIGHTS, CONFIG, PROVENANCE, TRAIN_STATE = "model.safetensors", "config.json", "provenance.json", "train_state.pt"
_TIED = "transformer.lm_head.weight"  # the same tensor as transformer.wte.weight


class CheckpointError(RuntimeError):
    """A checkpoint directory is missing, corrupt, or does not match the model it is loaded into."""


def git_commit() -> str | None:
    """HEAD of the repository this file lives in (+ "-dirty" with uncommitted tracked changes), or None."""
    root = Path(__file__).resolve().parents[2]
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5, cwd=root)
        if out.returncode:
            return None
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True,
                               text=True, timeout=5, cwd=root).stdout.strip()
        return out.stdout.strip() + ("-dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return None


def provenance(data: dict | None = None, seeds: dict | None = None, metrics: dict | None = None) -> dict:
    return {"command": " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]), "commit": git_commit(),
            "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "data": data or {}, "seeds": seeds or {},
            "metrics": metrics or {}}


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def save(path, model: torch.nn.Module, config: dict, prov: dict, train_state: dict | None = None,
         fmt: str = FORMAT) -> Path:
    """Write a checkpoint directory atomically. ``config``: JSON-able (policy config, vocab words, stats); ``fmt``:
    what kind of model it holds (the policy's by default; the goal localiser writes its own)."""
    from safetensors.torch import save_file

    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    state = {k: v.detach().contiguous() for k, v in model.state_dict().items() if k != _TIED}
    save_file(state, str(tmp / WEIGHTS))
    meta = {"format": fmt, "version": VERSION, **config, "weights_sha256": _sha256(tmp / WEIGHTS),
            "n_params": int(sum(v.numel() for v in state.values()))}
    (tmp / CONFIG).write_text(json.dumps(meta, indent=1) + "\n")
    (tmp / PROVENANCE).write_text(json.dumps(prov, indent=1, default=float) + "\n")
    if train_state is not None:
        torch.save(train_state, tmp / TRAIN_STATE)
    old = path.with_name(f".{path.name}.old-{os.getpid()}")
    if path.exists():
        path.rename(old)
    tmp.rename(path)
    shutil.rmtree(old, ignore_errors=True)
    return path


def read_config(path, fmt: str = FORMAT) -> dict:
    """The checkpoint's config.json, checked for format (``fmt``) and version."""
    path = Path(path)
    f = path / CONFIG
    if not path.is_dir():
        raise CheckpointError(f"{path}: no checkpoint directory")
    if not f.is_file():
        raise CheckpointError(f"{f}: missing (not a {fmt} checkpoint)")
    try:
        meta = json.loads(f.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise CheckpointError(f"{f}: corrupt JSON ({e})") from None
    if not isinstance(meta, dict) or meta.get("format") != fmt:
        raise CheckpointError(f"{f}: not a {fmt} checkpoint (format={meta.get('format') if isinstance(meta, dict) else None!r})")
    if meta.get("version") != VERSION:
        raise CheckpointError(f"{f}: version {meta.get('version')!r}, this code reads version {VERSION}")
    return meta


def load_weights(path, model: torch.nn.Module, meta: dict) -> None:
    """Load ``model.safetensors`` into ``model`` after checking its hash; any mismatch → CheckpointError."""
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    f = Path(path) / WEIGHTS
    if not f.is_file():
        raise CheckpointError(f"{f}: missing")
    digest = _sha256(f)
    if digest != meta.get("weights_sha256"):
        raise CheckpointError(f"{f}: corrupt (sha256 {digest[:12]}… but config.json says "
                              f"{str(meta.get('weights_sha256'))[:12]}…)")
    try:
        state = load_file(str(f))
    except (SafetensorError, OSError, ValueError) as e:
        raise CheckpointError(f"{f}: unreadable safetensors ({e})") from None
    own = {k: v for k, v in model.state_dict().items() if k != _TIED}
    missing, unexpected = sorted(set(own) - set(state)), sorted(set(state) - set(own))
    wrong = [f"{k}: file {tuple(state[k].shape)} vs model {tuple(own[k].shape)}" for k in own
             if k in state and state[k].shape != own[k].shape]
    if missing or unexpected or wrong:
        raise CheckpointError(f"{f}: does not match the model of config.json: missing {missing[:5]}, unexpected "
                              f"{unexpected[:5]}, shape mismatches {wrong[:5]}")
    model.load_state_dict(state, strict=False)


def load_train_state(path) -> dict | None:
    f = Path(path) / TRAIN_STATE
    if not f.is_file():
        return None
    try:
        return torch.load(f, map_location="cpu", weights_only=False)
    except Exception as e:  # torch raises many kinds on a torn file
        raise CheckpointError(f"{f}: unreadable training state ({type(e).__name__}: {e})") from None


def read_provenance(path) -> dict:
    f = Path(path) / PROVENANCE
    try:
        return json.loads(f.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise CheckpointError(f"{f}: unreadable provenance ({e})") from None


__all__ = ["CheckpointError", "FORMAT", "VERSION", "git_commit", "load_train_state", "load_weights", "provenance",
           "read_config", "read_provenance", "save"]
